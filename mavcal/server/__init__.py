"""`mavcal serve`: the HTTP API over a station's rigs and the fleet's results store."""
