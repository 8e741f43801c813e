"""The operator's station: a web HMI served by the supervisor.

* :mod:`supervisor.hmi.config`: ``[supervisor.hmi]`` (on, host, port, TLS).
* :mod:`supervisor.hmi.feed`: one scan's outputs, inputs and telemetry as the
  JSON sample the page draws (pure, no I/O).
* :mod:`supervisor.hmi.server`: the web server (aiohttp: pages, websocket,
  login, commands), run as a child process of the supervisor so that neither
  its work nor its garbage collections reach the 10 ms scan; it talks to the
  supervisor over its stdin/stdout (JSON lines). The same page views a
  finished run's output folder (:mod:`supervisor.hmi.runview`).
* ``static/``: the page, its script and style, and uPlot (MIT, vendored with
  its licence): nothing comes from a CDN.
"""
