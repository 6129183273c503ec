"""``dstdata serve``: browse a store in a web browser (read-only, confined to the store).

A local web page lists the store's domains with their intrinsics, shows each domain's frames
as a paged grid of thumbnails and, per frame, the RGB with its depth, valid mask, masks,
segmentation and prediction layers as overlays that can be switched on and off; sparse
(LiDAR) depth is drawn as coloured points.  The server is the standard library's
``ThreadingHTTPServer`` (:mod:`dstdata.view.serve.server`); what it shows comes from the public
reading API (:mod:`dstdata.view.serve.views`); the page is package data (``static/``).

From Python: ``server = make_server("store", port=0)`` binds a free port on 127.0.0.1,
``server.url`` says where, ``server.serve_forever()`` serves until ``server.shutdown()``.
"""

from __future__ import annotations

from dstdata.view.serve.server import MAX_PAGE, StoreBrowser, StoreServer, make_server

__all__ = ["MAX_PAGE", "StoreBrowser", "StoreServer", "make_server"]
