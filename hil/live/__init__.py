"""The live console: a browser page (Bokeh server) showing the platform while a run goes on
(:class:`~hil.live.snapshot.LiveSnapshot`) or after it (``hil view RUN_DIR``), with Park and
E-stop buttons feeding a :class:`~hil.live.snapshot.CommandInbox`. See ``docs/live.md``."""
