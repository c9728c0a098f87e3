"""The batched engine: N robots of one design in one C loop, bit-identical per robot to single runs.

:func:`pipebot.hil.batch.engine.run_batch` is the entry point; hil/batch/inputs.py makes
what the C loop reads, hil/batch/clib.py loads the C loop's library (its sources
in hil/batch/c, built by hil/batch/build.py).
"""
