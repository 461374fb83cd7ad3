"""Scoring runs: metrics, the oracle, the budget.

Layer 6 of docs/architecture.md, "Layers".
"""
