"""Looking at a store: the per-domain summary table (:mod:`~dstdata.view.info`) and frame
previews (:mod:`~dstdata.view.preview`)."""
