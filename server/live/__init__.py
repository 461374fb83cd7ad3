"""The live mediation server: the sans-IO parties on the wall clock, over HTTP and WebSockets.

``create_app(settings, clock)`` (:mod:`mmteleop.server.live.app`) builds the FastAPI app;
:mod:`mmteleop.server.live.engine` drives the node and the remote sites and emulates the
links; :mod:`mmteleop.server.live.sessionlog` is the crash-safe session log;
the network client of a console is :mod:`mmteleop.console.app.client`.
"""
