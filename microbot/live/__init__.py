"""The live view: a Foxglove WebSocket server fed while a run steps (``server``), one virtual rig's world served live
(``world``), one server kept open across a command's logs (``session``) and the ``--live [HOST:]PORT`` address
(``address``, standard library only). The recorded MCAP code is ``microbot.logging``."""
