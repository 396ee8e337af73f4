"""The running uavfuse version: the installed package's metadata (``uavfuse --version``, ``build_info``)."""

from __future__ import annotations

__all__ = ["package_version"]


def package_version() -> str:
    """``pyproject.toml``'s version as installed (wheel or editable); ``"unknown"`` when not installed."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("uavfuse")
    except PackageNotFoundError:
        return "unknown"
