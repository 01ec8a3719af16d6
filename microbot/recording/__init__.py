"""A run's rollouts recorded: the rollout logger that turns batches of steps into MCAP segments (in a writer process)
and, with ``--live``, into the live view (``microbot.live``)."""
