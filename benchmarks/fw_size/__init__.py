"""The parts of benchmarks/size_report.py: the images' sizes against the budget, and the control step's cost.

- :mod:`fw_size.image_sizes` -- flash and RAM per image, per object file, per
  library member (``arm-none-eabi-size`` and the link map);
- :mod:`fw_size.step_costs` -- instructions per control step over PIL, the step's
  flash and stack, for pipebot's two steps and the CMSIS-style one.
"""
