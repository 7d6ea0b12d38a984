"""Variant selection and the libLLVM check that must fire before LLVM can abort."""

from __future__ import annotations

import subprocess

import pytest

from conftest import assert_one_line_error
from optisim.errors import OptisimError
from optisim.render import variant


def fake_ldconfig(monkeypatch, listing: str) -> None:
    def run(cmd, **kwargs):
        return subprocess.CompletedProcess(cmd, 0, stdout=listing, stderr="")

    monkeypatch.setattr(variant.subprocess, "run", run)
    monkeypatch.setattr(variant.ctypes.util, "find_library", lambda name: None)
    monkeypatch.delenv("DRJIT_LIBLLVM_PATH", raising=False)
    variant.llvm_status.cache_clear()


@pytest.fixture(autouse=True)
def fresh_status():
    variant.llvm_status.cache_clear()
    yield
    variant.llvm_status.cache_clear()


def test_newest_libllvm_is_chosen(monkeypatch):
    fake_ldconfig(monkeypatch, "\tlibLLVM-15.so.1 (libc6,x86-64) => /usr/lib/libLLVM-15.so.1\n"
                               "\tlibLLVM.so.19.1 (libc6,x86-64) => /usr/lib/libLLVM.so.19.1\n")
    status = variant.llvm_status()
    assert status.ok and status.version == 19 and status.path.endswith("libLLVM.so.19.1")


@pytest.mark.parametrize("listing", ["\tlibLLVM-14.so.1 (libc6,x86-64) => /usr/lib/libLLVM-14.so.1\n"
                                     "\tlibLLVM-15.so.1 (libc6,x86-64) => /usr/lib/libLLVM-15.so.1\n", ""])
def test_old_or_missing_libllvm_is_one_clear_line(monkeypatch, listing, cli):
    fake_ldconfig(monkeypatch, listing)
    monkeypatch.setattr(variant, "_cuda_works", lambda: False)
    status = variant.llvm_status()
    assert not status.ok
    with pytest.raises(OptisimError, match="libllvm19"):
        variant.choose_variant("auto")
    with pytest.raises(OptisimError, match=">= 16"):
        variant.choose_variant("llvm")
    # the scalar variant needs no LLVM
    assert variant.choose_variant("scalar") == "scalar_rgb"
    result = cli("render", "wall", "--out", "/tmp/never.exr")
    assert_one_line_error(result, "libLLVM")


def test_cuda_is_preferred_when_it_works(monkeypatch):
    monkeypatch.setattr(variant, "_cuda_works", lambda: True)
    assert variant.choose_variant("auto") == "cuda_ad_mono"
    assert variant.default_preset("cuda_ad_mono") == "full"
    assert variant.default_preset("llvm_ad_mono") == "small"


def test_cuda_request_without_a_device_is_refused(monkeypatch):
    monkeypatch.setattr(variant, "_cuda_works", lambda: False)
    with pytest.raises(OptisimError, match="CUDA"):
        variant.choose_variant("cuda")


def test_threads_setting(monkeypatch):
    monkeypatch.setenv("OPTISIM_THREADS", "2")
    assert variant.render_threads() == 2
    monkeypatch.setenv("OPTISIM_THREADS", "zero")
    with pytest.raises(OptisimError, match="OPTISIM_THREADS"):
        variant.render_threads()


def test_doctor_reports_llvm(cli):
    result = cli("doctor")
    assert "libLLVM" in result.out and "variant" in result.out
    assert result.code == (0 if variant.llvm_status().ok else 1)
