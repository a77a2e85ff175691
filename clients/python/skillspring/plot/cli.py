"""``python -m skillspring.plot``: the figures of ``save_all`` from the files ``skill`` writes,
each file checked (one line naming it when it is bad or of another skill)."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Sequence

import numpy as np

from ..data import Demos, Frame, Model, Reproduction, load_demos
from ..errors import InvalidInput
from .offline import save_all


def load_frames(path) -> list[Frame]:
    """The frames of a ``*.frames.json`` situation (docs/formats.md)."""
    with open(path, encoding="utf-8") as f:
        d = json.load(f)
    if not isinstance(d, dict) or "frames" not in d or set(d) - {"frames", "input"}:
        raise InvalidInput("a frames file is an object with `frames` (and optionally `input`)")
    out = []
    for j, f in enumerate(d["frames"]):
        if not isinstance(f, dict) or set(f) != {"A", "b"}:
            raise InvalidInput(f"frame {j} must be an object with exactly `A` and `b`")
        out.append(Frame.of((f["A"], f["b"]), np.shape(f["A"])[-1], f"frame {j}"))
    return out


_EPILOG = """\
figures written (those the given files allow):
  {prefix}paths.FMT      demonstrations (grey), reproduction x (black), attractor (dashed), stochastic
                         reproductions (thin), the situation's frames as small axes, and the GMM
                         components in the situation (ellipses at 1 and 2 std; ellipsoids in 3-D) when
                         the reproduction carries them (a .npz from Reproduction.save_npz); 3-D data
                         without --dims: the 3-D view beside its top (x-y) and side (x-z) views
  {prefix}attractor.FMT  per dimension vs t: attractor with its +-2 std band, x, samples
  {prefix}relevance.FMT  relevance of each candidate frame vs t (Fig. 5 of the paper)
  {prefix}loglik.FMT     mean log-likelihood per EM iteration
example:
  skill train reach.demos.json --components 5 -o reach.model.json
  skill reproduce reach.model.json --frames new.frames.json --x0=0,0,0 --samples 3 -o new.repro.json
  python -m skillspring.plot --model reach.model.json --repro new.repro.json \\
      --demos reach.demos.json --frames new.frames.json --out figs"""


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m skillspring.plot",
        description="Draw a trained skill and its reproduction (what `skill train` and "
        "`skill reproduce` wrote) and print the path of each figure written.",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--model", metavar="M.model.json", help="model from `skill train -o`")
    p.add_argument("--repro", metavar="R.repro.json",
                   help="reproduction from `skill reproduce -o`, or a .npz of Reproduction.save_npz")
    p.add_argument("--demos", metavar="D.demos.json",
                   help="demonstrations to draw under the reproduction")
    p.add_argument("--frames", metavar="F.frames.json",
                   help="the situation reproduced in (its frames are drawn)")
    p.add_argument("--out", default=".", metavar="DIR",
                   help="folder for the figures (created; default .)")
    p.add_argument("--prefix", default="", help="prepended to every file name")
    p.add_argument("--format", default="png", choices=["png", "pdf", "svg"], help="default png")
    p.add_argument("--dims", metavar="I,J",
                   help="the two dimensions drawn in paths (default 0,1; 3-D data without --dims "
                   "gets a 3-D view)")  # fmt: skip
    return p


def _load(what: str, path: str, loader):
    """loader(path), or a _CliError naming the file and what is wrong with it."""
    try:
        return loader(path)
    except Exception as e:  # whatever a parser raises on a bad file, the user gets one line
        if isinstance(e, OSError) and e.strerror:
            reason = e.strerror
        elif isinstance(e, KeyError):
            reason = f"missing key {e}"
        else:
            reason = str(e) or type(e).__name__
        if reason.startswith(f"{path}: "):  # load_demos already names the file
            reason = reason[len(path) + 2 :]
        raise _CliError(f"cannot read {what} {path}: {reason}") from None


class _CliError(Exception):
    """A one-line error for the command line (exit code 2)."""


def _load_demos(path) -> Demos:
    demos = load_demos(path)
    if not demos.demos:
        raise InvalidInput("holds no demonstrations")
    return demos


def _check_fit(args, model, rep, demos, frames) -> None:
    """Files that load but belong to different skills: say which, rather than draw nonsense."""
    shapes = {}  # file -> (D, P)
    if model is not None:
        shapes[args.model] = (model.dim, len(model.frame_names))
    if rep is not None:
        shapes[args.repro] = (rep.x.shape[1], rep.relevance.shape[1])
    if demos is not None:
        shapes[args.demos] = (demos.demos[0].x.shape[1], len(demos.frame_names))
    if frames is not None:
        shapes[args.frames] = (frames[0].A.shape[-1] if frames else None, len(frames))
    (first, (d0, p0)), *rest = shapes.items()
    for path, (d, p) in rest:
        if d is not None and d0 is not None and d != d0:
            raise _CliError(f"{path} is {d}-D but {first} is {d0}-D")
        if p != p0:
            raise _CliError(f"{path} has {p} frames but {first} has {p0}")


def main(argv: Sequence[str] | None = None) -> int:
    """The command line (see ``python -m skillspring.plot --help``); returns the exit code:
    0, or 2 for a bad or missing file (one line on stderr)."""
    args = _parser().parse_args(argv)
    try:
        if not (args.model or args.repro or args.demos):
            raise _CliError("nothing to draw: give --model, --repro and/or --demos")
        dims = None
        if args.dims:
            try:
                dims = tuple(int(v) for v in args.dims.split(","))
            except ValueError:
                raise _CliError(f"--dims must be two integers like 0,2, got {args.dims!r}") from None
        model = _load("model", args.model, Model.load) if args.model else None
        rep = _load("reproduction", args.repro, Reproduction.load) if args.repro else None
        demos = _load("demonstrations", args.demos, _load_demos) if args.demos else None
        frames = _load("frames", args.frames, load_frames) if args.frames else None
        _check_fit(args, model, rep, demos, frames)
        written = save_all(args.out, rep, model, demos, frames, args.prefix, args.format, dims)
    except (_CliError, ValueError) as e:  # ValueError: files that load but cannot be drawn
        print(f"skillspring.plot: error: {e}".replace("\n", " "), file=sys.stderr)
        return 2
    except ImportError as e:
        print(f"skillspring.plot: {e}", file=sys.stderr)
        return 1
    if rep is not None and rep.world_mu is None:
        print(f"note: {args.repro} holds no world-frame GMM components, so paths has no ellipses; "
              "save the trainer's reproduction with Reproduction.save_npz to draw the GMM",
              file=sys.stderr)  # fmt: skip
    for path in written:
        print(path)
    return 0
