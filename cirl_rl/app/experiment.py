"""What every recipe does around the trainer: the entry checks, the expert and its demonstrations, resuming,
``summary.json`` and the figures. Kept out of the recipes so that they read top to bottom in one screen.

The pieces live in :mod:`~cirl_rl.app.entry` (the error boundary and the input checks), :mod:`~cirl_rl.app.setup`
(expert, demonstrations), :mod:`~cirl_rl.app.resume` and :mod:`~cirl_rl.app.summary`; this module gathers their
public names, the ones the recipes import.
"""

from __future__ import annotations

from .entry import announce, check_training_inputs, input_file, output_dir_for, run_cli, user_errors, world_of
from .resume import check_resume_file, resume_from
from .setup import first_episode_mask, make_expert, pm5_convergence, prepare, sample_demonstrations
from .summary import (
    SUMMARY_KEYS,
    THESIS_FINAL,
    common_summary,
    convergence_summary,
    print_summary,
    summarise,
    write_figures,
    write_outputs,
)

__all__ = [
    "SUMMARY_KEYS",
    "THESIS_FINAL",
    "announce",
    "check_resume_file",
    "check_training_inputs",
    "common_summary",
    "convergence_summary",
    "first_episode_mask",
    "input_file",
    "make_expert",
    "output_dir_for",
    "pm5_convergence",
    "prepare",
    "print_summary",
    "resume_from",
    "run_cli",
    "sample_demonstrations",
    "summarise",
    "user_errors",
    "world_of",
    "write_figures",
    "write_outputs",
]
