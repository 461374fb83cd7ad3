"""The console's network client and its viser UI.

Layer 5 of docs/architecture.md, "Layers".
"""
