"""The command line: ``mmteleop`` and its subcommands.

Layer 6 of docs/architecture.md, "Layers".
"""
