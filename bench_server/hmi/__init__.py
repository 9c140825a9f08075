"""The web HMI's static files: pages, script, style and the vendored uPlot.

Served by :mod:`bench_server.io.hmi_endpoint`.
"""
