"""Each dataset's evaluation protocol in the paper: which split trains, which one is the test
set, the crop its scores use, and the ground truth its test frames must carry.

``dsttrain run`` takes a domain's roles from here when the config does not name them
(``[splits]``, docs/pipeline.md), keyed by the domain's ``dataset`` attribute (the adapter's
name).  The split values are what the adapter writes in the ``split`` column, or — for KITTI —
the name of a split list the domain was ingested with (its ``split_lists`` attribute maps a
list to the labels it gave: ``eigen_zhou`` → ``train``/``val``, ``eigen_benchmark`` → ``test``).

Sources: the paper's supplement, "Datasets" (KITTI: Eigen split, scored on the Eigen benchmark's
652 frames with the annotated depth maps; DDAD: "we refer to the validation dataset as our test
dataset"; nuScenes: "the official evaluation split … we applied the Garg crop"; vKITTI2: "the
first 90 % of images for training and the rest for testing").
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["DEFAULT_PROTOCOL", "PROTOCOLS", "Protocol", "protocol"]


@dataclass(frozen=True)
class Protocol:
    """``train`` / ``test``: the split (or split list) of each role; ``crop``: the crop the
    test set is scored with (``garg``, ``eigen`` or ``none``); ``test_depth_files``: a path
    fragment every test frame's depth file must contain (None: any GT); ``test_depth_hint``:
    what to do when it does not; ``ingest``: how to ingest the domain for this protocol."""

    train: str
    test: str
    crop: str = "none"
    test_depth_files: str | None = None
    test_depth_hint: str = ""
    ingest: str = ""


PROTOCOLS: dict[str, Protocol] = {
    "kitti": Protocol(
        "eigen_zhou", "eigen_benchmark", crop="garg",
        test_depth_files="proj_depth/groundtruth/",
        test_depth_hint="the Eigen benchmark is scored on KITTI's annotated depth maps: unpack "
                        "data_depth_annotated under ROOT and ingest with --depth annotated",
        ingest="dstdata ingest kitti ROOT --split eigen_zhou,eigen_benchmark; dst ships the "
               "eigen_benchmark list but not eigen_zhou's: copy monodepth2's "
               "splits/eigen_zhou/train_files.txt and val_files.txt into "
               "ROOT/splits/eigen_zhou/ first"),
    "ddad": Protocol("train", "val", ingest="dstdata ingest ddad ROOT --camera CAMERA_01"),
    "nuscenes": Protocol("train", "val", crop="garg",
                         ingest="dstdata ingest nuscenes ROOT --camera CAM_FRONT"),
    "vkitti2": Protocol("train", "test",
                        ingest="dstdata ingest vkitti2 ROOT --split clone,15-deg-left,"
                               "15-deg-right,30-deg-left,30-deg-right --test-fraction 0.1"),
}
"""The paper's protocol per ``dataset`` attribute."""

DEFAULT_PROTOCOL = Protocol("train", "test")
"""Any other dataset (the ``folder`` adapter, the synthetic world): splits ``train``/``test``."""


def protocol(dataset: str | None) -> Protocol:
    """The :class:`Protocol` of ``dataset`` (:data:`DEFAULT_PROTOCOL` when it has none).

    >>> protocol("ddad").test, protocol("kitti").crop, protocol("folder").train
    ('val', 'garg', 'train')
    """
    return PROTOCOLS.get(dataset or "", DEFAULT_PROTOCOL)
