"""MCAP recording of a swarm's key space, replay onto Zenoh, and offline reports.

Format (decisions, see `mcap_io`): one MCAP channel per Zenoh key, JSON messages
(`message_encoding = "json"`) with one JSON Schema per message kind (`schemas`), so Foxglove
decodes them without a plugin. The JSON document is the message's wire map (the msgpack map
the codec sends, field for field); replay packs it back with msgpack and re-validates and
re-encodes it with `transport.codec`, so what goes on the wire is what the codec would send.
"""
