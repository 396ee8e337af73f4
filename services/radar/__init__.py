"""Radar agent: FMCW dwell -> range profile -> detections -> micro-Doppler -> class scores.

Pure DSP stages (numpy/scipy only, no I/O), one module each:
``dwell_check`` (validate a dwell, derive its waveform), ``range_profile``, ``detection``
(clutter suppression + OS-CFAR), ``separation`` (slow-time signals per target),
``direction`` (angles from rx phase differences), ``gabor`` (Gaussian-window STFT),
``microdoppler`` (body Doppler, tip speed, cepstrum flash rate, blade count),
``classifier`` (features -> calibrated scores, ONNX via onnxruntime), ``chain`` (wires
them). The service edge: ``agent`` (Zenoh / replay), ``analyze`` and ``plot``.
"""
