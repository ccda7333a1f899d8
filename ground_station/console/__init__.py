"""The operator console (``odin-gs console``) and the replan of a flying vehicle (``odin-gs replan``)."""
