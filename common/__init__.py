"""uavfuse common core: config, wire contract, bus seam, geometry, decision fusion.

Public API::

    from common.config import load_site, SiteConfig, ConfigError
    from common.messages import CameraDetections, RadarDetections, Alert, ...
    from common.codec import encode, decode, WireError
    from common import keys
    from common.bus import Bus
    from common.camera_model import PinholeCamera
    from common.triangulation import triangulate_rays
    from common.radar_model import RadarGeometry
    from common.decision import fuse
"""
