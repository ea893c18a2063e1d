"""A sweep file run end to end: its keys (`config`), the data it needs (`prepare`), the runner and its
parts (`sweep`, `parts`), the batch ceiling (`ceiling`), the tables (`tables`), and the report with its
findings and figures (`report`, `findings`, `plots`)."""
