"""The datasets of the paper's protocol: what shapes one and its hash (`config`), the jitted step that
scans, featurizes and labels a batch of poses (`step`), the draws of both rooms and the cache (`build`),
the file format and its reading (`file`) and the label statistics (`stats`)."""
