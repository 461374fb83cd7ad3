"""The virtual-time runtime.

Layer 5 of docs/architecture.md, "Layers".
"""
