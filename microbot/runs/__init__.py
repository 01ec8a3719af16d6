"""The runs layer: run folders, checkpoints (read as data only), and loading a policy from a run, a ``.pt`` or
``pid`` for any app."""
from microbot.runs.checkpoints import checkpoint_config, checkpoint_file, load_checkpoint, migrate_config, save_atomic
from microbot.runs.dirs import has_run, logs_root, new_run_dir, output_dir, prepare_run_dir, source_label
from microbot.runs.policy import PID, PolicySource, actor_from, base_of, load_policy, load_widened, make_pid

__all__ = [
    "PID", "PolicySource", "actor_from", "base_of", "checkpoint_config", "checkpoint_file", "has_run",
    "load_checkpoint", "load_policy", "load_widened", "logs_root", "make_pid", "migrate_config", "new_run_dir",
    "output_dir", "prepare_run_dir", "save_atomic", "source_label",
]
