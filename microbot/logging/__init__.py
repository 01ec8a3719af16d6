"""Recorded rollouts: MCAP files with Foxglove's well-known schemas, opened in Foxglove or Lichtblick with the layout.

``microbot.recording`` writes them (``RolloutLogger``); here is what a file holds and how it is read back:
``writer`` (MCAP segments, resume, failed writes), ``channels`` (one channel type per topic), ``schemas`` (topics,
JSON Schemas), ``scene`` (3D entities), ``rows`` (plot rows and events), ``episodes`` (episode tracking), ``gather``
(device-side slicing and host copy), ``clock`` (log times), ``images`` (JPEG), ``check`` (verify a file as a viewer
uses it, seeks included), ``replay`` (``microbot replay FILE.mcap``), ``layout`` (builds
``assets/foxglove/microbot-layout.json``) and ``errors``. The live view is ``microbot.live``.
"""
from .errors import LiveViewError, LoggingError, WriterDied

__all__ = ["LiveViewError", "LoggingError", "WriterDied"]
