"""The compiled CPU core of the shared-softmax kernel: the same function as the eager blocks,
independent of the thread count, built once into its cache, and a clear fallback without it."""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from ampattention import native_core
from ampattention.shared_softmax import differential_pairs_shared_softmax

B, H, E = 2, 3, 8
needs_compiler = pytest.mark.skipif(
    native_core._compiler() is None, reason="no C++ compiler on this machine"
)


def _inputs(n: int, m: int):
    g = torch.Generator().manual_seed(0)
    q = torch.randn(B, n, 2 * H, E, generator=g, requires_grad=True)
    k = torch.randn(B, m, 2 * H, E, generator=g, requires_grad=True)
    v = torch.randn(B, m, H, 2 * E, generator=g, requires_grad=True)
    lam = torch.tensor(0.43, requires_grad=True)
    weight = (1.0 + 0.1 * torch.randn(2 * E, generator=g)).requires_grad_()
    return q, k, v, lam, weight


def _masks(n: int, m: int) -> dict[str, torch.Tensor | None]:
    g = torch.Generator().manual_seed(1)
    key_padding = torch.zeros(B, 1, 1, m)
    key_padding[0, ..., -3:] = float("-inf")
    return {
        "none": None,
        "key_padding": key_padding,  # (b, 1, 1, m)
        "per_map": torch.randn(B, 2 * H, n, m, generator=g),  # a mask for every map
        "shared": torch.randn(n, m, generator=g).t().contiguous().t(),  # strided (n, m)
    }


def _run(core: str, n: int, m: int, mask, is_causal: bool, query_weights=None):
    """Heads, CMRR term and every gradient of one forward + backward through ``core``."""
    q, k, v, lam, weight = _inputs(n, m)
    heads, term = differential_pairs_shared_softmax(
        q,
        k,
        v,
        lam,
        mask=mask,
        is_causal=is_causal,
        cmrr=True,
        query_weights=query_weights,
        norm_weight=weight,
        output_scale=0.7,
        core=core,
    )
    g = torch.Generator().manual_seed(2)
    (heads * torch.randn(heads.shape, generator=g)).sum().add(3.0 * term).backward()
    return [heads.detach(), term.detach()] + [x.grad for x in (q, k, v, lam, weight)]


@needs_compiler
def test_the_core_builds_and_loads_where_a_compiler_exists() -> None:
    status = native_core.status()
    assert status.available, status.reason
    assert status.library is not None
    assert status.library.exists()


@needs_compiler
@pytest.mark.parametrize("mask_name", ["none", "key_padding", "per_map", "shared"])
@pytest.mark.parametrize(
    ("n", "m", "is_causal"), [(37, 29, False), (200, 200, True), (5, 61, False)]
)
def test_compiled_core_matches_the_eager_blocks(mask_name, n, m, is_causal) -> None:
    mask = _masks(n, m)[mask_name]
    weights = torch.ones(B, n)
    weights[1, -4:] = 0.0  # padded queries, not counted in the CMRR mean
    eager = _run("eager", n, m, mask, is_causal, weights)
    compiled = _run("compiled", n, m, mask, is_causal, weights)
    names = ("heads", "term", "q", "k", "v", "lam", "weight")
    for name, a, b in zip(names, eager, compiled, strict=True):
        # Within 1e-5 of the tensor's largest entry: λ's and the norm weight's gradients are
        # sums over every row, whose float32 rounding depends on the order of the sum (and the
        # core's exponential is within 20 ulp, not 1).
        scale = max(1.0, a.abs().max().item())
        torch.testing.assert_close(b, a, atol=1e-5 * scale, rtol=1e-5, msg=f"{name} differs")


@needs_compiler
@pytest.mark.parametrize("mask_name", ["none", "key_padding", "per_map", "shared"])
@pytest.mark.parametrize(("n", "m", "is_causal"), [(37, 29, False), (64, 64, True)])
@pytest.mark.parametrize("with_norm", [True, False])
def test_inference_gives_the_training_forwards_heads(mask_name, n, m, is_causal, with_norm):
    """Without autograd the core multiplies the value once by P2 − λ·P1; the heads are those of
    the training forward, which multiplies it by both maps."""
    mask = _masks(n, m)[mask_name]
    q, k, v, lam, weight = _inputs(n, m)
    norm = {"norm_weight": weight, "output_scale": 0.7} if with_norm else {}
    trained, _ = differential_pairs_shared_softmax(
        q, k, v, lam, mask=mask, is_causal=is_causal, core="compiled", **norm
    )
    with torch.no_grad():
        inferred, term = differential_pairs_shared_softmax(
            q, k, v, lam, mask=mask, is_causal=is_causal, core="compiled", **norm
        )
    assert term is None
    torch.testing.assert_close(inferred, trained.detach(), atol=1e-5, rtol=1e-5)
    eager, _ = differential_pairs_shared_softmax(
        q, k, v, lam, mask=mask, is_causal=is_causal, core="eager", **norm
    )
    torch.testing.assert_close(inferred, eager.detach(), atol=1e-5, rtol=1e-5)


def _core_outputs(n: int, m: int) -> list[torch.Tensor]:
    """The core's forward and backward outputs on fixed token-major inputs, with a mask, the
    norm and the CMRR coefficients."""
    g = torch.Generator().manual_seed(3)
    b, h, f = 3, 2, 2 * E
    pairs = b * h
    q = torch.randn(b, n, 2 * h, E, generator=g)
    k = torch.randn(b, m, 2 * h, E, generator=g)
    v = torch.randn(b, m, h, f, generator=g)
    mask = torch.randn(pairs, 1, 1, m, generator=g)
    weight = 1.0 + 0.1 * torch.randn(f, generator=g)
    maps, neg_lse = torch.empty(pairs, 2, n, f), torch.empty(pairs, 2, n)
    heads = torch.empty(b, n, h, f)
    norms = [torch.empty(pairs, n) for _ in range(3)]
    ops = native_core.core()
    ops.forward(
        q, k, v, mask, True, 16, E**-0.5, 0.4, weight, 0.7, 1e-5, maps, neg_lse, heads, *norms
    )  # fmt: skip
    grad_heads = torch.randn(b, n, h, f, generator=g)
    alpha, beta = torch.randn(pairs, n, generator=g), torch.randn(pairs, n, generator=g)
    grads = [torch.empty_like(q), torch.empty_like(k), torch.empty_like(v)]
    grad_lam, grad_weight = torch.empty(pairs), torch.empty(pairs, f)
    ops.backward(
        q, k, v, mask, True, 16, E**-0.5, 0.4, weight, 0.7, maps, neg_lse, norms[2], grad_heads,
        alpha, beta, *grads, grad_lam, grad_weight,
    )  # fmt: skip
    return [maps, neg_lse, heads, *norms, *grads, grad_lam, grad_weight]


@needs_compiler
def test_the_core_does_not_depend_on_the_thread_count() -> None:
    """Each (pair, tile) of the forward and each pair of the backward is one thread's alone:
    no sum is split between threads, so 1 and 2 threads give the same bits."""
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        single = _core_outputs(70, 70)
        torch.set_num_threads(max(2, threads))
        multi = _core_outputs(70, 70)
    finally:
        torch.set_num_threads(threads)
    for a, b in zip(single, multi, strict=True):
        assert torch.equal(a, b)


@needs_compiler
def test_bad_inputs_get_a_clear_error() -> None:
    ops = native_core.core()
    q, k = torch.randn(1, 4, 2, 8, dtype=torch.float64), torch.randn(1, 4, 2, 8)
    v = torch.randn(1, 4, 1, 16)
    outputs = [torch.empty(1, 2, 4, 16), torch.empty(1, 2, 4), torch.empty(1, 4, 1, 16)]
    outputs += [torch.empty(1, 4) for _ in range(3)]
    with pytest.raises(RuntimeError, match="q must be a float32 CPU tensor"):
        ops.forward(q, k, v, None, False, 16, 1.0, 0.5, None, 1.0, 1e-5, *outputs)
    with pytest.raises(RuntimeError, match=r"expected q \(b, n, 2h, e\)"):
        ops.forward(q.float(), k, torch.randn(1, 5, 1, 16), None, False, 16, 1.0, 0.5, None,
                    1.0, 1e-5, *outputs)  # fmt: skip
    with pytest.raises(RuntimeError, match=r"maps must have shape \[1, 2, 4, 16\]"):
        ops.forward(q.float(), k, v, None, False, 16, 1.0, 0.5, None, 1.0, 1e-5,
                    torch.empty(1, 2, 4, 8), *outputs[1:])  # fmt: skip
    q, k, v, lam, _ = _inputs(4, 4)
    with pytest.raises(ValueError, match="float32 on the CPU"):
        differential_pairs_shared_softmax(q.double(), k.double(), v.double(), lam, core="compiled")


@needs_compiler
def test_a_build_is_reused_and_leaves_no_partial_file(tmp_path: Path) -> None:
    first = native_core.build(tmp_path)
    stamp = first.stat().st_mtime_ns
    assert native_core.build(tmp_path) == first
    assert first.stat().st_mtime_ns == stamp  # not rebuilt
    digest = native_core.digest_path(first)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([first.name, digest.name])


# A stand-in for the core, so that the digest tests compile in a second, not a minute.
_TINY_SOURCE = 'extern "C" int ampattention_tiny_core() { return 7; }\n'
# A library someone else put at the cache path: loading it runs its constructor, which leaves
# a mark on disk, so a test sees whether it was ever loaded.
_PLANTED_SOURCE = """
#include <cstdio>
__attribute__((constructor)) static void planted() {
    if (FILE* f = std::fopen("MARKER", "w")) std::fclose(f);
}
"""


@pytest.fixture
def tiny_core(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The module builds a tiny source into a fresh cache; returns the library's cache path."""
    source = tmp_path / "tiny_core.cpp"
    source.write_text(_TINY_SOURCE)
    monkeypatch.setattr(native_core, "SOURCE", source)
    cache = tmp_path / "cache"
    monkeypatch.setenv("AMPATTENTION_CACHE_DIR", str(cache))
    compiler = native_core._compiler()
    return cache / f"shared_softmax_core-{native_core._fingerprint(compiler)}.so"


def _plant(path: Path, marker: Path) -> bytes:
    """Compile, at ``path``, a library that creates ``marker`` when it is loaded."""
    source = path.parent / "planted.cpp"
    source.write_text(_PLANTED_SOURCE.replace("MARKER", str(marker)))
    subprocess.run(
        [native_core._compiler(), "-shared", "-fPIC", str(source), "-o", str(path)], check=True
    )
    source.unlink()
    return path.read_bytes()


def _digest_line(library: Path) -> str:
    return f"{hashlib.sha256(library.read_bytes()).hexdigest()}  {library.name}\n"


@needs_compiler
def test_a_build_records_the_digest_of_the_library_beside_it(tiny_core: Path) -> None:
    library = native_core.build()
    assert library == tiny_core
    assert native_core.digest_path(library).read_text() == _digest_line(library)
    assert not [p for p in library.parent.iterdir() if p.name.startswith(".")]  # no temporaries


@needs_compiler
@pytest.mark.parametrize("digest", ["none", "another file's", "garbage"])
def test_a_library_its_build_did_not_vouch_for_is_rebuilt_not_loaded(
    tiny_core: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture, digest: str
) -> None:
    """A library at the predicted cache path with no digest, or a digest that is not its own,
    is never loaded: the core is built again over it, and that build is what loads."""
    marker = tmp_path / "planted-library-was-loaded"
    tiny_core.parent.mkdir()
    planted = _plant(tiny_core, marker)
    recorded = tiny_core.with_name(tiny_core.name + ".sha256")  # where the docs say it is
    if digest == "another file's":
        recorded.write_text(f"{hashlib.sha256(b'something else').hexdigest()}  {tiny_core.name}\n")
    elif digest == "garbage":
        recorded.write_text("not a digest\n")
    with caplog.at_level(logging.WARNING, logger="ampattention.native_core"):
        status = native_core._load()
    assert not marker.exists(), "the planted library was loaded"
    assert status.available, status.reason
    assert status.library == tiny_core
    assert tiny_core.read_bytes() != planted  # rebuilt from the (tiny) source
    assert recorded.read_text() == _digest_line(tiny_core)
    assert "building it again instead of loading it" in caplog.text


@needs_compiler
def test_a_library_swapped_after_its_build_is_not_loaded(
    tiny_core: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The digest is checked again right before loading: a library that a build returned but
    that no longer matches (replaced in between, and again on the retry) is refused, and the
    kernel falls back with the reason."""
    marker = tmp_path / "planted-library-was-loaded"
    built = native_core.build()

    def build_then_swap(directory: Path | None = None) -> Path:
        _plant(built, marker)  # after the "build": the digest on disk is the real build's
        return built

    monkeypatch.setattr(native_core, "build", build_then_swap)
    status = native_core._load()
    assert not marker.exists(), "the swapped-in library was loaded"
    assert not status.available
    assert status.reason.startswith("not loaded: ")
    assert "does not match the digest its build wrote" in status.reason


@needs_compiler
def test_a_failed_build_reports_the_compiler_output(tmp_path, monkeypatch) -> None:
    broken = tmp_path / "broken.cpp"
    broken.write_text("this is not C++;\n")
    monkeypatch.setattr(native_core, "SOURCE", broken)
    with pytest.raises(RuntimeError, match=r"compiling broken\.cpp failed") as error:
        native_core.build(tmp_path / "cache")
    assert "error" in str(error.value)
    assert not any((tmp_path / "cache").iterdir())  # the partial output is removed


_PROBE = """
import json, torch
from ampattention import native_core
from ampattention import AmpAttention
layer = AmpAttention(16, 2)
layer(torch.randn(1, 5, 16)).sum().backward()  # runs, on the eager blocks
status = native_core.status()
print(json.dumps({"available": status.available, "reason": status.reason}))
"""


@pytest.mark.parametrize(
    ("env", "expected", "warns"),
    [
        ({"CXX": "no-such-compiler-anywhere"}, "no C++ compiler found (set CXX", True),
        ({"AMPATTENTION_NATIVE": "0"}, "turned off by AMPATTENTION_NATIVE=0", False),
    ],
)
def test_without_the_core_the_layer_runs_and_says_why(tmp_path, env, expected, warns) -> None:
    environment = dict(os.environ, AMPATTENTION_CACHE_DIR=str(tmp_path), **env)
    result = subprocess.run(
        [sys.executable, "-c", _PROBE], capture_output=True, text=True, env=environment, check=True
    )
    status = json.loads(result.stdout.strip().splitlines()[-1])
    assert status["available"] is False
    assert status["reason"].startswith(expected)
    warning = "the compiled CPU core is unavailable"
    assert (warning in result.stderr) == warns, result.stderr
    assert result.stderr.count(warning) <= 1  # once per process
    assert not any(tmp_path.iterdir())  # nothing was built


def test_the_compiler_is_the_one_cxx_names(monkeypatch) -> None:
    monkeypatch.setenv("CXX", "no-such-compiler-anywhere")
    assert native_core._compiler() is None
    monkeypatch.delenv("CXX")
    assert native_core._compiler() == next(
        (found for name in ("c++", "g++", "clang++") if (found := shutil.which(name))), None
    )
