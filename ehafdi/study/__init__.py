"""The one place that knows the whole pipeline (scenario → plant → estimators → bank → analysis).

The CLI is a thin layer over these functions; each submodule serves one command group.
"""
