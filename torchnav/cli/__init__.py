"""The ``torchnav`` command line: one module per subcommand (:data:`COMMANDS`).

Subcommands: ``estimate`` (wall distances at given poses, or from camera images with
``--images``), ``render`` (depth, disparity and flow arrays; camera images with
``--images``), ``figure3`` (the paper's Fig. 3 panels), ``train`` (the tabular Q-learner, or
``--learner dqn``), ``reproduce`` (the paper's six experiments), ``accuracy`` (the image
sensors against the analytic ones), ``bench`` (speed), ``audit`` (near-wall bins),
``robustness`` (accuracy under perturbations), ``learn-perturbed`` (the learners under
one moderate level of each perturbation) and ``sweep`` (a grid of training runs over
configuration keys, on this machine or a Ray cluster). ``estimate``, ``render`` and
``robustness`` read a run's ``config.toml`` (``--config``) and dotted-key overrides
(``--set perturb.flow_sigma_px=0.2``). Bad input prints one line on stderr and exits with
status 2; nothing half-written is left behind.

Each subcommand's module (``torchnav.cli.train``, ...) has ``add_arguments(parser)`` and
``run(args) -> int``; the options several share (``--out``, ``--scene``, ``--seed``,
``--json``, ``--quiet``, ``--threads``, ``--config``/``--set``) are declared once in
:mod:`torchnav.cli.common`.

Outputs go through :mod:`torchnav.io`: an output path that exists and is not a regular file
(a folder, FIFO, device node such as ``/dev/null``, or a link to one) is refused before any
work, never replaced; ``render`` writes to standard output where ``--out`` or ``--png`` is
``-``. Errors name the option and the path as given.

``train``, ``reproduce``, ``sweep`` and the other training commands import :mod:`training`
inside their functions — the one place where the dependency ``layers <- torchnav <-
training`` is reached upward, which keeps ``torchnav estimate`` quick to start.
"""

from torchnav.cli.app import COMMANDS, DEFAULT_THREADS, build_parser, main
from torchnav.cli.common import CliError

__all__ = ["COMMANDS", "DEFAULT_THREADS", "CliError", "build_parser", "main"]
