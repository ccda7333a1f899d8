"""Stage 4: thrust allocation (wrench -> eight bounded thrusts, unusable thrusters at zero)."""

from odin_fc.allocator.allocation import Allocator

__all__ = ["Allocator"]
