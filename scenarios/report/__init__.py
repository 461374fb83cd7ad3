"""The report: runs, sweeps, tables and figures.

Layer 6 of docs/architecture.md, "Layers".
"""
