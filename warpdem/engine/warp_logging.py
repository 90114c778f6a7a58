"""Warp's console output: quiet unless asked for (the CLI's ``--verbose``, a worker process started by one)."""

from __future__ import annotations


def configure_warp_logging(verbose: bool = False) -> None:
    """Quiet by default: Warp's CUDA banner and ``Module ... load ... took ... ms`` lines are informational
    messages, hidden unless ``verbose`` (warnings and errors always show). Warp >= 1.19 filters by
    ``wp.config.log_level``; older releases by ``wp.config.quiet``. Call before Warp initialises."""
    import warp as wp

    if hasattr(wp, "LOG_WARNING"):
        wp.config.log_level = wp.LOG_INFO if verbose else wp.LOG_WARNING
    wp.config.quiet = not verbose
