"""Descriptor methods declare their needs and options; the CLI sets any option by name."""

from __future__ import annotations

import inspect
from pathlib import Path

import pytest

from logloc.cli import build_parser, main
from logloc.descriptors import (
    DenseVLAD,
    DescriptorMethod,
    HybridDescriptor,
    Thumbnail,
    method_class,
)
from logloc.errors import DescriptorError
from logloc.mapdb import load_map
from tests.logfactory import simple_spec, write_log


def test_needs_are_declared_on_the_class() -> None:
    assert (DenseVLAD.needs_fit, DenseVLAD.needs_labels, DenseVLAD.trained) == (True, False, False)
    assert (HybridDescriptor.needs_fit, HybridDescriptor.needs_labels, HybridDescriptor.trained) == (False, True, True)
    assert (Thumbnail.needs_fit, Thumbnail.needs_labels, Thumbnail.trained) == (False, False, False)
    # labels are part of the one describe() signature: callers never need a type: ignore
    assert "labels" in inspect.signature(DescriptorMethod.describe).parameters
    assert "training-free" not in (DescriptorMethod.__doc__ or "").splitlines()[0]


def test_options_parse_by_their_declared_type() -> None:
    assert DenseVLAD.parse_options(["pca_dim=256", "sizes=4,8", "power=0.5"]) == {
        "pca_dim": 256, "sizes": (4, 8), "power": 0.5}
    assert HybridDescriptor.parse_options(["weights=none", "semantic-source=labels"]) == {
        "weights": None, "semantic_source": "labels"}
    with pytest.raises(DescriptorError, match=r"no option 'pca'; options: long_side, sizes"):
        DenseVLAD.parse_options(["pca=3"])
    with pytest.raises(DescriptorError, match=r"pca_dim='many': expected int"):
        DenseVLAD.parse_options(["pca_dim=many"])
    with pytest.raises(DescriptorError, match="expected name=value"):
        Thumbnail.parse_options(["width"])
    assert {o.name for o in method_class("thumbnail").option_specs()} == {"width", "height", "patch"}


def test_help_lists_every_methods_options(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        build_parser().parse_args(["build-map", "--help"])
    out = capsys.readouterr().out
    assert "--method-opt NAME=VALUE" in out
    assert "pca_dim=0  output dims after PCA whitening" in out and "width=32" in out


def test_cli_method_opt_reaches_the_map(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = write_log(tmp_path, "ros2-mcap", simple_spec(12), name="maplog")
    out = tmp_path / "map.mcap"
    assert main(["-q", "build-map", str(log), "-o", str(out), "--method", "densevlad",
                 "--method-opt", "long_side=32", "--method-opt", "k=4", "--method-opt", "pca_dim=5",
                 "--method-opt", "kmeans_iterations=3"]) == 0
    mp = load_map(out)
    assert mp.method.options()["pca_dim"] == 5 and mp.method.options()["k"] == 4
    assert mp.dim == 5  # PCA-whitened to the asked dims
    capsys.readouterr()
    assert main(["-q", "build-map", str(log), "-o", str(tmp_path / "m2.mcap"), "--method", "thumbnail",
                 "--method-opt", "pca_dim=5"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no option 'pca_dim'" in err
