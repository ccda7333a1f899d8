"""ODIN flight controller: the onboard executor (firmware in the loop)."""
