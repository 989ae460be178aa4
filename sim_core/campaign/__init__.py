"""Monte-Carlo campaigns: thousands of seeded flights of the closed loop, per arm, against the
paper's error bound.

- ``spec``: the campaign document (pydantic; JSON or YAML) and the per-scenario draws;
- ``streams``: per-scenario disturbance streams (seeded by (seed, scenario) only);
- ``engine``: a shard of scenarios flown and reduced (rows and band histograms);
- ``bound``: the contraction robustness bound evaluated for the campaign;
- ``results``: the table, the bands, the summary and the figure;
- ``ray_engine``: the same shards as Ray tasks (ray is imported only there);
- ``run``: the driver (``run_campaign``).
"""

from sim_core.campaign.run import run_campaign
from sim_core.campaign.spec import Campaign, CampaignError, load, parse

__all__ = ["Campaign", "CampaignError", "load", "parse", "run_campaign"]
