"""Built-in stages. Importing this package registers them (see mhad_ext.pipeline.stage)."""
from . import mocap  # noqa: F401
