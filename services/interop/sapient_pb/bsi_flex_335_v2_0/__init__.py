"""BSI Flex 335 v2.0 message modules (generated; see :mod:`services.interop.gen_protos`)."""
