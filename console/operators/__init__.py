"""Operators: scripted behaviours and the human agent.

Layer 3 of docs/architecture.md, "Layers".
"""
