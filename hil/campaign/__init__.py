"""Campaigns: many seeded worlds, run on an engine, kept in a store, reported, compared.

- ``points``: settings and sweep grids (any ``rate`` / ``controller.*`` / ``robot.*`` key), one run's task;
- ``executors``: where runs execute (this process, a local pool, a Dask cluster), one interface;
- ``store``: one SQLite row per run, written as it finishes (``--resume``);
- ``stats``: reports, sweep tables, comparisons with confidence intervals;
- ``progress``, ``figures``: the bar and the HTML report; ``cli``: ``python -m hil.campaign``.
"""

from hil.campaign.engine import CampaignSpec, run_campaign
from hil.campaign.stats import format_report, report

__all__ = ["CampaignSpec", "format_report", "report", "run_campaign"]
