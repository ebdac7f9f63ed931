"""The ``orchestrator``: a run's layout and sequence, its child processes, recorder, summary."""
