"""Package data: the Jinja2 templates that pipebot generate renders (see designer/codegen.py)."""
