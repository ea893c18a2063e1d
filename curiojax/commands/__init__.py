"""The command layer: one module per `curiojax` subcommand, the only code that sees `argparse`.

Each module's `main(args)` reads the parsed arguments, checks them (a `ConfigError` for a bad one),
calls the functional API with plain values and writes the files; `curiojax.cli` builds the parser.
"""
