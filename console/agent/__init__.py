"""The console agent ``c_i`` and its parts (sans-IO).

Layer 3 of docs/architecture.md, "Layers".
"""
