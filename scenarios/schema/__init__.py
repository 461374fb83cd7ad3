"""The scenario schema and what a run records (the trace).

Layer 4 of docs/architecture.md, "Layers".
"""
