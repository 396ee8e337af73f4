"""SAPIENT (BSI Flex 335 v2.0) and Cursor-on-Target bridges: uavfuse as a good citizen of other systems."""
