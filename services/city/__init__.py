"""City scale: fusion sharded by cells over a Zenoh router mesh, handover, one city picture.

Modules: :mod:`cells` (the cell grid and which sensors see a set of cells), :mod:`ownership`
(rendezvous hashing of cells over the live shards), :mod:`handover` (track identity across
shards from their published states), :mod:`merge` (the city picture's track-to-track
merge), :mod:`city_keys` (key expressions), :mod:`shard` and :mod:`picture` (the two
services), :mod:`mesh` (district and core routers), :mod:`command` (``uavfuse city``),
:mod:`sim_city` (``uavfuse sim city``).
"""
