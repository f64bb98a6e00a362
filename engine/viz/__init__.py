"""Looking at episodes outside the pipeline: Rerun recordings (``egoengine view``).

Needs the ``viz`` extra (``pip install 'egoengine[viz]'``: ``rerun-sdk``); imported lazily,
so the rest of ``engine`` never needs it.
"""

from .recording import ENTITY_ROOTS, ViewError, write_recording

__all__ = ["ENTITY_ROOTS", "ViewError", "write_recording"]
