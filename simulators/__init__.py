"""uavfuse simulators: scenario model, camera renderer, FMCW radar synthesiser, playback."""
