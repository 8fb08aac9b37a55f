"""Built-in stages. Importing this package registers them (see mhad_ext.pipeline.stage)."""
from . import debias, estimate, hampel, match, mocap, register, sync  # noqa: F401
