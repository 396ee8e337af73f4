"""uavfuse services: thin entry points (CLI, agents, fusion, router, tools)."""
