import json
from pathlib import Path

import pytest

from dstdata.cli import main
from dstdata.store import Store


def test_info_prints_one_row_per_domain(filled_store: Store, capsys: pytest.CaptureFixture[str]
                                        ) -> None:
    assert main(["info", filled_store.url]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split()[:3] == ["domain", "kind", "frames"]
    row = out[1].split()
    assert row[:5] == ["fake", "native", "10", "train:10", "48x24"]
    assert main(["info", filled_store.url, "--json"]) == 0
    (d,) = json.loads(capsys.readouterr().out)
    assert d["frames"] == 10 and d["k_distinct"] == 1 and 0.2 < d["depth_coverage"] < 0.4


def test_validate_exit_codes(filled_store: Store, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["validate", filled_store.url, "--deep"]) == 0
    assert "OK: 0 error(s)" in capsys.readouterr().out
    assert main(["validate", filled_store.url, "--domain", "nope", "--json"]) == 1
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] is False and report["findings"][0]["value"] == "nope"
    with pytest.raises(SystemExit) as e:
        main(["validate"])
    assert e.value.code == 2


def test_library_errors_print_type_and_message(tmp_path: object,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("StoreError: ") and "no dst store here" in err


@pytest.mark.parametrize("depth", ["velodyne", "annotated"])
def test_ingest_passes_the_depth_choice_to_the_reader(tmp_path: Path, depth: str) -> None:
    from dstdata.store import open_store
    from dstdata.synth import SynthConfig, synthesize

    root = tmp_path / "kitti"
    synthesize("kitti", root, SynthConfig(frames=3, size=(96, 32)))
    store = tmp_path / "s"
    assert main(["ingest", "kitti", str(root), str(store), "--depth", depth]) == 0
    assert open_store(store).domain("kitti").attrs["depth_source"] == depth
