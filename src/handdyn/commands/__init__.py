"""CLI sub-commands, one module per command; each defines ``register(app)``.

Kept apart from ``handdyn.cli`` so that each stage owns its command without touching the others.
"""
