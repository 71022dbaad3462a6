"""Replays macaw rollouts (native/src/record.rs) in 3D with viser."""

__version__ = "0.1.0"
