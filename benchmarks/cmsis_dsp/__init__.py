"""The CMSIS-DSP comparison (benchmarks/bench_cmsis_compare.py): its C, and its stages as modules.

- cl_tools.py -- the one-line error, the bounded tool runs, the folders;
- cl_image.py -- the comparison image (cl_bench_main.c) built for one core;
- cl_inputs.py -- paper-3 recorded over sil and read back; the stall inputs;
- cl_run.py -- every variant's step run in QEMU on those inputs, timed with SysTick;
- cl_compare.py -- the CMSIS-style torques against pipebot's bit-true model, by source;
- cmsis_like.py -- the CMSIS-style step's scales and its bit-true model;
- qemu_console.py -- a test image's line console in QEMU (also the Cortex-M self-test's).

Imported as ``cmsis_dsp`` with benchmarks/ on sys.path (the benchmark scripts put it there).
"""
