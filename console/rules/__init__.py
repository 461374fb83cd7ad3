"""The console's pure rules: roles, the threshold, fusion and the tracker.

Layer 3 of docs/architecture.md, "Layers".
"""
