"""On-board half: mission definitions, grid/state encoding, policy files and the companion process.

Depends on numpy, pyyaml and pymavlink only; never imports ``sim``.
"""
