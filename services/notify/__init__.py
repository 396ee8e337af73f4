"""``uavfuse notify``: the site's alerts delivered out of the site (webhooks, MQTT)."""
