"""The interface on the wire: topics, QoS, conversions, CDR, validation, node parameters."""
