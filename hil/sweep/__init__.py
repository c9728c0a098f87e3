"""``pipebot sweep``: one scenario over many parameter values, on this machine's cores or a Dask cluster.

spec_files.py reads SPEC.toml (its schema: hil/contract/sweep_schema.py); estimate.py says what the sweep will
take and holds it to the limits; plan.py turns the spec into runs, designs and the checks they are judged by;
engines.py runs a chunk of runs; local.py and dask_runner.py spread the chunks; results.py makes the table and
summary.json; figures.py draws them; sweep_report.py writes report.html; progress.py tells how far it is.
The built-in specs are in specs/; docs/sweep.md is the reference.
"""
