"""``uav-vlc view``: the operator's page, live from a flight folder or an MQTT broker.

Ground-side only: nothing here runs in the flight process, and nothing here can command
the vehicle (the server answers GET and HEAD only; the broker client only subscribes).

- :mod:`~companion.view.model` what the page shows at a mission time, from the records
- :mod:`~companion.view.folder` tails a flight folder's journals and tlog (live or finished)
- :mod:`~companion.view.broker` subscribes to the companion's MQTT topics
- :mod:`~companion.view.server` the HTTP server: the page, ``/api/state``, the SSE stream
- :mod:`~companion.view.app` the command line and the tick that drives the stream
"""
