"""
An orchestrated run as an API: :func:`run` starts the nodes, records the run, summarises.

The ``orchestrator`` command is a thin layer over it (:mod:`avo_ismc.ros.orchestrator`). One
vehicle runs as :class:`~avo_ismc.ros.single_run.Run`, whose docstring gives the sequence;
several as :class:`~avo_ismc.ros.fleet_run.FleetRun`.
"""

import sys

from avo_ismc.ros.fleet_run import FleetRun
from avo_ismc.ros.run_config import RunConfig
from avo_ismc.ros.single_run import Run, RunOutcome
from avo_ismc.ros.supervisor import Interrupts

__all__ = ['run', 'Run', 'RunOutcome']


def run(config: RunConfig, interrupts: Interrupts = None, out=sys.stdout,
        err=sys.stderr) -> RunOutcome:
    """
    Run ``config`` to the end (see :mod:`avo_ismc.ros.single_run`); return its outcome.

    ``interrupts`` counts the signals that stop the run; by default SIGINT and SIGTERM are
    taken over for the duration of the run (which must then be in the main thread).
    """
    interrupts = interrupts or Interrupts().install()
    kind = FleetRun if config.scenario.is_fleet else Run
    try:
        return kind(config, interrupts, out, err).execute()
    finally:
        interrupts.release()
