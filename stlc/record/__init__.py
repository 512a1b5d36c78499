"""Recording episodes to MCAP and reading them back (``stlc check`` reads ``.mcap`` traces).

Importing this package registers the MCAP trace reader for ``.mcap`` files.
"""

from ..traces import register_reader
from .reader import Recording, read_mcap_traces, read_recording
from .writer import EpisodeRecord, Recorder, StlRecordError

register_reader(".mcap", read_mcap_traces)

__all__ = ["Recorder", "EpisodeRecord", "StlRecordError", "Recording", "read_recording", "read_mcap_traces"]
