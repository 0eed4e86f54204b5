"""Seeing the rover: the telemetry as Foxglove channels with well-known schemas, recorded to
MCAP by the SIL and relayed live by ``econav view`` over the Foxglove WebSocket protocol beside a
small web page (docs/viewer.md).

| module       | job                                                                       |
|--------------|---------------------------------------------------------------------------|
| ``schemas``  | JSON Schemas of the telemetry channels, from the telemetry declaration    |
| ``world``    | the terrain, obstacles, start, goal and oracle route a viewer draws       |
| ``scene``    | telemetry and truth -> Foxglove messages (the channel table)              |
| ``mcapsink`` | those messages to MCAP: log time = sim time, publish time = wall          |
| ``endpoint`` | where a viewer attaches (7447 or the printed endpoint) as a Zenoh client  |
| ``relay``    | Zenoh -> the Foxglove WebSocket server, and the page's history            |
| ``page``     | the page's HTTP server (``page.html``)                                    |
| ``client``   | a small Foxglove WebSocket client that decodes with the advertised schemas |

Needs the ``[sim]`` extra (foxglove-sdk); the onboard controller never imports it.
"""
