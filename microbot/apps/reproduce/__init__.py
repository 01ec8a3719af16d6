"""The reproduction report (``microbot reproduce``): its plan, the zoo-backed base, the items and the rig items."""
