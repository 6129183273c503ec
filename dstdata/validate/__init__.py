"""``dstdata validate``: every check of a store, each problem a :class:`Finding`.

:mod:`~dstdata.validate.store` runs them (manifest, schema, arrays, intrinsics, neighbours,
depth); :mod:`~dstdata.validate.layers` checks layers, :mod:`~dstdata.validate.geometry` the
road plane against the declared camera height (``--geometry``), with the road-plane maths in
:mod:`~dstdata.validate.road_plane`.
"""

from dstdata.validate.store import Finding, validate_store

__all__ = ["Finding", "validate_store"]
