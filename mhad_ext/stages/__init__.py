"""Built-in stages. Importing this package registers them (see mhad_ext.pipeline.stage)."""
from . import cmu, debias, estimate, evaluate, hampel, match, mocap, register, simulate, sync  # noqa: F401
