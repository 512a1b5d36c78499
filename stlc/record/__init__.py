"""Recording episodes to MCAP (Foxglove-ready) and drawing them.

Reading MCAP files back is the trace stage's job (``stlc.traces.read_recording``); it is
re-exported here for convenience.
"""

from ..errors import StlRecordError
from ..traces.mcap import Recording, read_mcap_traces, read_recording
from .writer import EpisodeRecord, Recorder

__all__ = ["Recorder", "EpisodeRecord", "StlRecordError", "Recording", "read_recording", "read_mcap_traces"]
