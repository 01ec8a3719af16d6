"""Evaluating trained policies: held-out evaluation, comparison with the PID, robustness."""
