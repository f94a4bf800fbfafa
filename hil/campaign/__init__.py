"""Campaigns: many deterministic lock-step runs of one system, swept or sampled, on an existing engine.

    from hil.campaign.spec import load_campaign
    from hil.campaign.engine import run_campaign
    campaign = load_campaign("campaigns/seed000.toml", quick=True)
    table = run_campaign(campaign, Path("out"), workers=2)        # or scheduler="tcp://127.0.0.1:8786"

One chain of modules, each importing only those before it:

    trajectory  the persistently exciting trajectory and the adaptive estimates replayed from the log
    params      what each parameter does to the system and the experiment (applied in the run's process)
    metrics     the metrics a campaign can ask for: the demo's step figures and signal statistics
    spec        the campaign file: base system, fixed, swept and sampled parameters, metrics (RunSpec)
    run         one run, isolated in a child process of its own (own names and run directory)
    table       the results table (CSV and Parquet), what resume reads
    engine      the local process pool or a Dask distributed cluster, progress
    report      plots of each metric against each swept parameter, the Markdown summary

docs/campaigns.md describes the file format and the engines.
"""
