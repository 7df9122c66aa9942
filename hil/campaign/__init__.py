"""`hil campaign`: a matrix of runs (scenarios x faults x seeds x overrides) on Dask distributed.

One module per concern: `matrix` (the TOML file, validated), `cells` (expansion and ids),
`execute` (one cell's run as a subprocess, its limit, its stored outcome), `checks` (pass
criteria as data), `runner` (the Dask client, resume and progress), `outputs` (campaign.json,
campaign.md, junit.xml) and `figure` (campaign.png).
"""
