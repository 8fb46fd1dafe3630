"""Brick traces: every frame sent to the brick and every reply, as JSON lines (to come)."""
