"""Built-in stages. Importing this package registers them (see mhad_ext.pipeline.stage)."""
from . import estimate, mocap  # noqa: F401
