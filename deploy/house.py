#!/usr/bin/env python3
"""The house's sizes, as a ratchet (deploy/lint.sh runs it).

Offenders, one kind each:
  readme   README.md at 200 lines or more (the size: its lines)
  fn       a non-test Rust fn or Python def over 80 lines (its lines, signature to closing brace
           or last line)
  file     a non-test Rust or Python source file over 700 lines (its lines, Rust's #[cfg(test)]
           items not counted)
  ref      a tracked file naming a document outside the repository: the design notes' bare
           names or the shared folder beside the checkout, except its data/ and bench/
           folders, which tests and benchmarks read as inputs (the size: how many times)
  arch     a crate or module that ARCHITECTURE.md does not name (always 1): every workspace
           crate's package name, and in the table row of its folder every module (a file or
           folder under src/ at any depth, a binary of src/bin/, a Python module of the
           client's package, a file of tests/support/, an integration test of tests/) by its
           name in backticks

Not counted as source (fn, file): files under a tests/, benches/ or examples/ folder, Python
test_*.py and conftest.py, Rust items under #[cfg(test)] and the files of a `#[cfg(test)]
mod NAME;`. The ref check reads every tracked
text file but this checker's own three (they must spell the names out).

The known list (deploy/house-known.txt, "kind size where" a line) holds the offenders accepted
today: each may only shrink. A new offender, or a known one grown, fails with its size and
limit. Known entries that shrank or went are reported, to be written down with --write-known.
"""

from __future__ import annotations

import argparse
import ast
import os
import re
import subprocess
import sys
from collections import defaultdict
from pathlib import Path
from typing import NamedTuple

README_LINES = 200  # README.md must stay under this
FN_LINES = 80
FILE_LINES = 700
# Spelled in pieces, so that this file does not name them itself.
# The shared folder's data and benchmark peer (`data/`, `bench/`) are inputs that tests and
# benchmarks read (they must not be copied in), not documents; anything else there is.
INPUTS = r"(?!/(?:data|bench)\b)"
NOTES = ["METHOD", "FORMATS", "DESIGN", "STYLE"]
OUTSIDE = [re.escape(".." + "/shared") + INPUTS] + [r"\b" + n + r"\.md\b" for n in NOTES]
OUTSIDE_RE = re.compile("|".join(OUTSIDE))
OWN = {"deploy/house.py", "deploy/house-known.txt", "tests/python/test_house.py"}
NOT_SOURCE_DIRS = {"tests", "benches", "examples"}


class Offender(NamedTuple):
    kind: str
    size: int
    where: str

    def line(self) -> str:
        return f"{self.kind} {self.size} {self.where}"


def tracked_files(root: Path) -> list[str]:
    """The repository's tracked files (git ls-files), or every file under a root without git."""
    if (root / ".git").exists():
        out = subprocess.run(["git", "-C", str(root), "ls-files", "-z"], check=True, capture_output=True)
        return sorted(p for p in out.stdout.decode().split("\0") if p and (root / p).is_file())
    found = []
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = [d for d in dirnames if not d.startswith(".") and d != "target"]
        found += [os.path.relpath(os.path.join(dirpath, f), root) for f in filenames]
    return sorted(p.replace(os.sep, "/") for p in found)


def is_source(path: str) -> bool:
    """A non-test Rust or Python source file."""
    parts = path.split("/")
    name = parts[-1]
    if not name.endswith((".rs", ".py")):
        return False
    if NOT_SOURCE_DIRS & set(parts[:-1]):
        return False
    return not (name.startswith("test_") or name == "conftest.py")


def mask_rust(text: str) -> str:
    """`text` with comments, strings and char literals blanked (newlines kept), so that braces
    and `fn` are only the code's."""
    out = list(text)
    i, n = 0, len(text)

    def blank(a: int, b: int) -> None:
        for k in range(a, min(b, n)):
            if out[k] != "\n":
                out[k] = " "

    while i < n:
        c = text[i]
        if text.startswith("//", i):
            j = text.find("\n", i)
            j = n if j < 0 else j
            blank(i, j)
            i = j
        elif text.startswith("/*", i):
            depth, j = 1, i + 2
            while j < n and depth:
                if text.startswith("/*", j):
                    depth, j = depth + 1, j + 2
                elif text.startswith("*/", j):
                    depth, j = depth - 1, j + 2
                else:
                    j += 1
            blank(i, j)
            i = j
        elif c in "rb" and (i == 0 or not (text[i - 1].isalnum() or text[i - 1] == "_")):
            m = re.match(r'b?r(#*)"', text[i:])
            if m:
                end = text.find('"' + m.group(1), i + m.end())
                j = n if end < 0 else end + 1 + len(m.group(1))
                blank(i, j)
                i = j
            elif text.startswith('b"', i) or text.startswith("b'", i):
                i += 1  # the literal itself is handled at its quote
            else:
                i += 1
        elif c == '"':
            j = i + 1
            while j < n and text[j] != '"':
                j += 2 if text[j] == "\\" else 1
            blank(i, j + 1)
            i = j + 1
        elif c == "'":
            # A char literal ('x', '\n', '\u{..}', '\''), or a lifetime ('a) left alone.
            if i + 1 < n and text[i + 1] == "\\":
                j = text.find("'", i + 3 if text[i + 2 : i + 3] == "'" else i + 2)
                j = n if j < 0 else j
                blank(i, j + 1)
                i = j + 1
            elif i + 2 < n and text[i + 2] == "'":
                blank(i, i + 3)
                i += 3
            else:
                i += 1
        else:
            i += 1
    return "".join(out)


def closing_brace(code: str, open_at: int) -> int:
    """The index of the brace closing the one at `open_at` (or the end of `code`)."""
    depth = 0
    for k in range(open_at, len(code)):
        if code[k] == "{":
            depth += 1
        elif code[k] == "}":
            depth -= 1
            if depth == 0:
                return k
    return len(code) - 1


TEST_MOD_FILE = re.compile(r"#\[cfg\(test\)\]\s*(?:#\[[^\]]*\]\s*)*(?:pub(?:\([^)]*\))?\s+)?mod\s+(\w+)\s*;")


def test_module_files(rel: str, code: str) -> set[str]:
    """The files of the `#[cfg(test)] mod NAME;` declarations in `rel` (masked `code`):
    NAME.rs or NAME/mod.rs beside a mod.rs, lib.rs or main.rs, else in the folder of rel's
    own name."""
    parent, name = rel.rsplit("/", 1) if "/" in rel else ("", rel)
    if name not in ("mod.rs", "lib.rs", "main.rs"):
        parent = f"{parent}/{name[:-3]}" if parent else name[:-3]
    base = f"{parent}/" if parent else ""
    return {f"{base}{m}{tail}" for m in TEST_MOD_FILE.findall(code) for tail in (".rs", "/mod.rs")}


TEST_ITEM = re.compile(r"#\[cfg\(test\)\]\s*(?:#\[[^\]]*\]\s*)*(?:pub(?:\([^)]*\))?\s+)?(?:mod|fn)\b")
FN = re.compile(r"\bfn\s+([A-Za-z_][A-Za-z0-9_]*)")


def rust_sizes(text: str) -> tuple[int, list[tuple[str, int]]]:
    """A Rust file's lines outside #[cfg(test)] items, and its fns (name, lines) outside them."""
    code = mask_rust(text)
    tests = []  # (start, end) character ranges of test items
    for m in TEST_ITEM.finditer(code):
        brace = code.find("{", m.end())
        semi = code.find(";", m.end())
        if brace < 0 or (0 <= semi < brace):
            continue  # `mod tests;`: the file itself is elsewhere
        tests.append((m.start(), closing_brace(code, brace)))
    test_lines = sum(code.count("\n", a, b) + 1 for a, b in tests)
    fns = []
    for m in FN.finditer(code):
        if any(a <= m.start() <= b for a, b in tests):
            continue
        # The body's brace: the first `{` after the signature's parentheses, unless `;` comes
        # first (a declaration without a body).
        k, depth = m.end(), 0
        while k < len(code):
            ch = code[k]
            if ch in "([":
                depth += 1
            elif ch in ")]":
                depth -= 1
            elif depth == 0 and ch in "{;":
                break
            k += 1
        if k >= len(code) or code[k] == ";":
            continue
        end = closing_brace(code, k)
        fns.append((m.group(1), code.count("\n", m.start(), end) + 1))
    return len(text.splitlines()) - test_lines, fns


def python_fns(text: str) -> list[tuple[str, int]]:
    """A Python file's defs (qualified name, lines from `def` to its last line, by indentation
    as Python's own parser reads it)."""
    fns = []

    def walk(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                fns.append((prefix + child.name, child.end_lineno - child.lineno + 1))
                walk(child, prefix + child.name + ".")
            elif isinstance(child, ast.ClassDef):
                walk(child, prefix + child.name + ".")
            else:
                walk(child, prefix)

    walk(ast.parse(text), "")
    return fns


def read_text(path: Path) -> str | None:
    try:
        data = path.read_bytes()
    except OSError:
        return None
    if b"\0" in data[:8192]:
        return None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return None


def offenders(root: Path) -> tuple[list[Offender], list[str]]:
    """Every offender under `root`, and the files that could not be read as source."""
    found, unreadable = [], []
    files = [(rel, read_text(root / rel)) for rel in tracked_files(root)]
    test_files = set()
    for rel, text in files:
        if text is not None and rel.endswith(".rs"):
            test_files |= test_module_files(rel, mask_rust(text))
    for rel, text in files:
        if text is None:
            continue
        if rel == "README.md":
            lines = len(text.splitlines())
            if lines >= README_LINES:
                found.append(Offender("readme", lines, rel))
        if rel not in OWN:
            refs = len(OUTSIDE_RE.findall(text))
            if refs:
                found.append(Offender("ref", refs, rel))
        if not is_source(rel) or rel in test_files:
            continue
        if rel.endswith(".rs"):
            lines, fns = rust_sizes(text)
        else:
            lines = len(text.splitlines())
            try:
                fns = python_fns(text)
            except SyntaxError as e:
                unreadable.append(f"{rel}: {e}")
                fns = []
        if lines > FILE_LINES:
            found.append(Offender("file", lines, rel))
        found += [Offender("fn", size, f"{rel}::{name}") for name, size in fns if size > FN_LINES]
    found += architecture_offenders(root, [rel for rel, _ in files], test_files)
    return found, unreadable


def crate_rows(text: str) -> dict[str, set[str]]:
    """ARCHITECTURE.md's table rows by the folder in their second cell (`proto/`): the names
    in the row's backticks, split at anything that is not part of a name."""
    rows = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) < 3:
            continue
        folder = re.fullmatch(r"`([\w./-]+/)`", cells[1])
        if folder:
            names = set()
            for token in re.findall(r"`([^`]+)`", line):
                names |= set(re.findall(r"[\w-]+", token))
            rows[folder.group(1)] = names
    return rows


def module_of(rel: str, crates: list[str]) -> tuple[str, str] | None:
    """(the crate folder, the module's name) of a file that is a module ARCHITECTURE.md must
    name, or None."""
    parts = rel.split("/")
    if rel.startswith("clients/python/skillspring/") and rel.endswith(".py"):
        # At any depth, as Rust's: a subpackage by its folder, its modules by their own names.
        inner = parts[3:-1] if parts[-1] == "__init__.py" else [*parts[3:-1], parts[-1].removesuffix(".py")]
        return ("clients/python/", inner[-1]) if inner and inner[-1] != "__main__" else None
    if not rel.endswith(".rs"):
        return None
    if rel.startswith("tests/") and len(parts) == 2:
        return ("tests/", parts[1].removesuffix(".rs"))
    if rel.startswith("tests/support/") and len(parts) == 3:
        name = parts[2].removesuffix(".rs")
        return None if name == "lib" else ("tests/", name)
    for crate in crates:
        if rel.startswith(crate + "src/"):
            inner = rel[len(crate) + 4 :].split("/")
            if inner[0] == "bin":
                return (crate, inner[1].removesuffix(".rs"))
            # A nested module by its own name (`em/init.rs`: init); a folder's mod.rs is the
            # folder's module.
            if inner[-1] == "mod.rs":
                inner = inner[:-1]
            name = inner[-1].removesuffix(".rs")
            return None if name in ("lib", "main") else (crate, name)
    return None


def architecture_offenders(root: Path, rels: list[str], test_files: set[str]) -> list[Offender]:
    arch = root / "ARCHITECTURE.md"
    manifests = [r for r in rels if r.endswith("/Cargo.toml")]
    if not arch.exists() or not manifests:
        return []
    text = arch.read_text()
    rows = crate_rows(text)
    crates = sorted((m.removesuffix("Cargo.toml") for m in manifests), key=len, reverse=True)
    found = []
    for manifest in manifests:
        m = re.search(r'^\[package\][^\[]*?^name\s*=\s*"([^"]+)"', (root / manifest).read_text(), re.MULTILINE | re.DOTALL)
        if m and f"`{m.group(1)}`" not in text:
            found.append(Offender("arch", 1, m.group(1)))
    seen = set()
    for rel in rels:
        if rel in test_files:
            continue
        module = module_of(rel, crates)
        if module is None or module in seen:
            continue
        seen.add(module)
        folder, name = module
        if name not in rows.get(folder, set()):
            found.append(Offender("arch", 1, f"{folder}{name}"))
    return found


def read_known(path: Path) -> list[Offender]:
    known = []
    if not path.exists():
        return known
    for number, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        kind, size, where = line.split(" ", 2)
        if not size.isdigit():
            raise SystemExit(f"{path}:{number}: not `kind size where`: {line}")
        known.append(Offender(kind, int(size), where))
    return known


LIMITS = {
    "readme": f"under {README_LINES} lines",
    "fn": f"at most {FN_LINES} lines",
    "file": f"at most {FILE_LINES} lines",
    "ref": "none (docs/method.md and docs/formats.md are the repository's own)",
    "arch": "named in ARCHITECTURE.md, in its crate's row",
}


def compare(found: list[Offender], known: list[Offender]) -> tuple[list[str], list[str]]:
    """(failures, notes): offenders new or grown; known ones that shrank or went. Offenders of
    one kind and place (a name defined twice in a file) are paired largest first."""
    by_key: dict[tuple[str, str], list[int]] = defaultdict(list)
    for o in known:
        by_key[(o.kind, o.where)].append(o.size)
    now: dict[tuple[str, str], list[int]] = defaultdict(list)
    for o in found:
        now[(o.kind, o.where)].append(o.size)
    failures, notes = [], []
    for key in sorted(set(by_key) | set(now)):
        kind, where = key
        was = sorted(by_key.get(key, []), reverse=True)
        is_ = sorted(now.get(key, []), reverse=True)
        for i, size in enumerate(is_):
            if i >= len(was):
                failures.append(f"new {kind} offender: {where} at {size} (limit: {LIMITS[kind]})")
            elif size > was[i]:
                failures.append(f"{kind} offender grew: {where} from {was[i]} to {size} (limit: {LIMITS[kind]})")
            elif size < was[i]:
                notes.append(f"{kind} shrank: {where} from {was[i]} to {size}")
        for size in was[len(is_) :]:
            notes.append(f"{kind} fixed: {where} (was {size})")
    return failures, notes


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        epilog=__doc__.split("\n", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--root", type=Path, default=Path(__file__).resolve().parents[1], help="the checkout (default: this script's)")
    parser.add_argument("--known", type=Path, help="the known list (default: ROOT/deploy/house-known.txt)")
    parser.add_argument("--write-known", action="store_true", help="write today's offenders as the known list and exit")
    args = parser.parse_args(argv)
    known_path = args.known or args.root / "deploy" / "house-known.txt"

    found, unreadable = offenders(args.root)
    for u in unreadable:
        print(f"house: cannot parse {u}", file=sys.stderr)
    counts = defaultdict(int)
    for o in found:
        counts[o.kind] += 1
    summary = ", ".join(f"{counts[k]} {k}" for k in LIMITS)
    if args.write_known:
        lines = sorted(o.line() for o in found)
        header = "# deploy/house.py's known offenders (kind size where): each may only shrink.\n"
        known_path.write_text(header + "".join(line + "\n" for line in lines))
        print(f"house: wrote {len(lines)} known offenders ({summary}) to {known_path}")
        return 0

    failures, notes = compare(found, read_known(known_path))
    for o in sorted(found):
        print(f"offender {o.line()}")
    for n in notes:
        print(f"note: {n} (python3 deploy/house.py --write-known records it)")
    print(f"house: {len(found)} offenders ({summary}), {len(failures)} new or grown")
    for f in failures:
        print(f"house: {f}", file=sys.stderr)
    if failures or unreadable:
        print("house: failed: shrink them, or split the function or file", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
