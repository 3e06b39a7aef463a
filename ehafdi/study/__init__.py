"""The one place that knows the whole pipeline (scenario → plant → estimators → bank → analysis).

Each submodule serves one command group; its study functions take the
:class:`~ehafdi.session.Session` (scenario, registry, bank, executor, progress) as their first
argument and read every run through its bank. ``Session`` exposes them as methods; the CLI builds
one Session per command and calls one of them.
"""
