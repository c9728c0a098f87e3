"""``pipebot sweep``: one scenario over many parameter values, on this machine's cores or a Dask cluster.

spec.py reads SPEC.toml; plan.py turns it into runs and designs; engines.py runs a chunk of runs;
local.py and dask_runner.py spread the chunks; results.py makes the table and summary.json; plots.py
draws them; progress.py tells how far it is. The built-in specs are in specs/.
"""
