"""The Dask worker plugin of `analysis.campaign.workers`: every worker runs `warm_up()` when it
joins (or when the plugin is registered), before its first trial.  Its own module, so that
importing the campaign runner does not import distributed."""

from __future__ import annotations

from distributed import WorkerPlugin


class WarmWorkers(WorkerPlugin):
    """Imports and compiled kernels loaded once per Dask worker (see `workers.warm_up`)."""

    name = "formsafe-warm"

    def setup(self, worker) -> None:
        from .workers import warm_up

        warm_up()
