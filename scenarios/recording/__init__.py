"""Recordings of runs and live sessions (MCAP).

Layer 6 of docs/architecture.md, "Layers".
"""
