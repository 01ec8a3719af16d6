"""Rollout logging: MCAP files with Foxglove's well-known schemas, opened in Foxglove or Lichtblick with the layout.

``RolloutLogger`` (``rollout_logger``) writes; ``microbot.logging.replay`` reads (``microbot replay FILE.mcap``);
``microbot.logging.layout`` builds ``assets/foxglove/microbot-layout.json``. Inside the logger, by concern:
``gather`` (device-side slicing and host copy), ``clock`` (log times), ``sink`` / ``worker`` (in-process or
background writer behind one interface), ``recorder`` (blocks -> messages), ``episodes`` (episode tracking),
``rows`` (plot rows and events), ``scene`` (3D entities), ``images`` (JPEG), ``writer`` (MCAP segments, resume,
failed writes), ``channels`` (one channel type per topic), ``schemas`` (topics, JSON Schemas), ``check`` (verify a
file as a viewer uses it, seeks included). Live view: ``live`` (the Foxglove SDK's WebSocket server behind a
bounded queue, ``RolloutLogger(live=...)``), ``live_world`` (the virtual rig's true state, ``rig virtual --live``).
"""
from .errors import LiveViewError, LoggingError, WriterDied
from .rollout_logger import RolloutLogger

__all__ = ["LiveViewError", "LoggingError", "RolloutLogger", "WriterDied"]
