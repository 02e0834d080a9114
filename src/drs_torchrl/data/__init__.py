"""Placeholder: this room is being built (see docs/design.md)."""
