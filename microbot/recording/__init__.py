"""A run's rollouts recorded: ``RolloutLogger`` (``rollout_logger``) turns batches of steps into MCAP segments and,
with ``--live``, into the live view (``microbot.live``). Inside it, by concern: ``sink`` / ``worker`` (an
in-process or background writer behind one interface) and ``recorder`` (blocks -> messages). What a file holds and
how it is read back is ``microbot.logging``."""
from .rollout_logger import RolloutLogger

__all__ = ["RolloutLogger"]
