"""deploy/house.py, the house's sizes as a ratchet, on synthetic checkouts under tmp_path (no
git there: every file counts as tracked)."""

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
spec = importlib.util.spec_from_file_location("house", ROOT / "deploy" / "house.py")
house = importlib.util.module_from_spec(spec)
spec.loader.exec_module(house)

# The outside names, in pieces (this file is one of the checker's own, but keep it honest).
SHARED = ".." + "/shared"
METHOD = "METHOD" + ".md"


def write(root: Path, rel: str, text: str) -> None:
    path = root / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def rust_fn(name: str, body_lines: int, indent: str = "") -> str:
    """A Rust fn of `body_lines + 2` lines whose body holds braces and a `fn` in strings,
    comments and char literals, which must not count."""
    body = [f'{indent}    let s{i} = "}} fn x() {{"; // }} {{' for i in range(body_lines - 2)]
    body += [f"{indent}    let c = '}}';", f"{indent}    let _l: &'static str = r#\"{{\"#;"]
    return "\n".join([f"{indent}fn {name}() {{", *body, f"{indent}}}"]) + "\n"


def py_def(name: str, body_lines: int) -> str:
    return "\n".join([f"def {name}():", *[f"    x{i} = {i}" for i in range(body_lines)]]) + "\n"


def run(root: Path, *args: str) -> int:
    return house.main(["--root", str(root), *args])


def test_sizes_of_each_kind(tmp_path):
    write(tmp_path, "README.md", "line\n" * 200)
    write(tmp_path, "src/lib.rs", rust_fn("long", 80) + rust_fn("short", 78))
    write(tmp_path, "pkg/mod.py", py_def("long", 81) + py_def("short", 79))
    write(tmp_path, "src/big.rs", "// x\n" * 701)
    write(tmp_path, "docs/a.md", f"see {METHOD} and {SHARED}/x, not docs/method.md\n")
    found, unreadable = house.offenders(tmp_path)
    assert unreadable == []
    assert sorted(found) == sorted(
        [
            house.Offender("readme", 200, "README.md"),
            house.Offender("fn", 82, "src/lib.rs::long"),
            house.Offender("fn", 82, "pkg/mod.py::long"),
            house.Offender("file", 701, "src/big.rs"),
            house.Offender("ref", 2, "docs/a.md"),
        ]
    )


def test_the_shared_data_and_bench_are_inputs_not_documents(tmp_path):
    """Tests read the reference data and the numpy peer from the shared folder (they may not
    be copied in); its other contents and the design notes' names are documents."""
    write(tmp_path, "tests/a.rs", f"// {SHARED}/data/pbdlib and {SHARED}/bench/np_tpgmm.py\n")
    write(tmp_path, "tests/b.rs", f"// {SHARED}/docs/x, {SHARED} beside, {SHARED}/database\n")
    write(tmp_path, "docs/c.md", "DESIGN" + ".md and " + "STYLE" + ".md\n")
    found, _ = house.offenders(tmp_path)
    assert sorted(found) == [house.Offender("ref", 2, "docs/c.md"), house.Offender("ref", 3, "tests/b.rs")]


def test_architecture_names_every_crate_and_module(tmp_path):
    """A crate's package name anywhere in backticks; its modules (at any depth, binaries,
    the Python package's, tests/support's, the integration tests) in its own table row."""
    write(tmp_path, "a/Cargo.toml", '[package]\nname = "crate-a"\n')
    write(tmp_path, "a/src/lib.rs", "")
    write(tmp_path, "a/src/named.rs", "")
    write(tmp_path, "a/src/deep/mod.rs", "#[cfg(test)]\nmod tests;\n")
    write(tmp_path, "a/src/deep/inner.rs", "")
    write(tmp_path, "a/src/deep/tests.rs", "")
    write(tmp_path, "a/src/bin/tool.rs", "")
    write(tmp_path, "b/Cargo.toml", '[package]\nname = "crate-b"\n')
    write(tmp_path, "b/src/main.rs", "")
    write(tmp_path, "b/src/other.rs", "")
    write(tmp_path, "clients/python/skillspring/__init__.py", "")
    write(tmp_path, "clients/python/skillspring/client.py", "")
    write(tmp_path, "clients/python/skillspring/lost.py", "")
    write(tmp_path, "clients/python/skillspring/pkg/__init__.py", "")
    write(tmp_path, "clients/python/skillspring/pkg/__main__.py", "")
    write(tmp_path, "clients/python/skillspring/pkg/part.py", "")
    write(tmp_path, "clients/python/skillspring/pkg/hidden.py", "")
    write(tmp_path, "tests/it.rs", "")
    write(tmp_path, "tests/support/helper.rs", "")
    rows = [
        "| crate | path | holds |",
        "| --- | --- | --- |",
        "| `crate-a` | `a/` | `named`, `deep` (`deep/inner`), the binary `tool` |",
        # crate-b's name is missing, and `named` in its row is another crate's module.
        "| the b crate | `b/` | `named` |",
        "| Python | `clients/python/` | `client`, `pkg` (`part`) |",
        "| tests | `tests/` | `it`; `tests/support` (`helper`) |",
    ]
    write(tmp_path, "ARCHITECTURE.md", "\n".join(rows) + "\n")
    found, _ = house.offenders(tmp_path)
    assert sorted(o for o in found if o.kind == "arch") == [
        house.Offender("arch", 1, "b/other"),
        house.Offender("arch", 1, "clients/python/hidden"),
        house.Offender("arch", 1, "clients/python/lost"),
        house.Offender("arch", 1, "crate-b"),
    ]


def test_tests_and_examples_are_not_source(tmp_path):
    long_rs = rust_fn("long", 100)
    write(tmp_path, "tests/it.rs", long_rs)
    write(tmp_path, "svc/benches/b.rs", long_rs)
    write(tmp_path, "examples/e.rs", long_rs)
    write(tmp_path, "pkg/test_x.py", py_def("long", 100))
    write(tmp_path, "pkg/conftest.py", py_def("long", 100))
    # A cfg(test) module: neither its fns nor its lines count.
    tested = "fn short() {}\n#[cfg(test)]\nmod tests {\n" + rust_fn("long", 100, "    ") + "}\n"
    write(tmp_path, "src/lib.rs", tested + "// pad\n" * 650)
    # A cfg(test) module in a file of its own, beside a mod.rs and below a plain module file.
    write(tmp_path, "src/a/mod.rs", "#[cfg(test)]\nmod tests;\n")
    write(tmp_path, "src/a/tests.rs", long_rs)
    write(tmp_path, "src/b.rs", "#[cfg(test)]\nmod checks;\n")
    write(tmp_path, "src/b/checks.rs", long_rs)
    found, _ = house.offenders(tmp_path)
    assert found == []


def test_the_known_list_accepts_only_shrinking(tmp_path, capsys):
    write(tmp_path, "src/lib.rs", rust_fn("long", 100))
    known = tmp_path / "known.txt"
    assert run(tmp_path, "--known", str(known)) == 1, "a new offender fails"
    assert "new fn offender: src/lib.rs::long at 102" in capsys.readouterr().err
    assert run(tmp_path, "--known", str(known), "--write-known") == 0
    assert "fn 102 src/lib.rs::long" in known.read_text()
    assert run(tmp_path, "--known", str(known)) == 0, "a known one as it was passes"

    write(tmp_path, "src/lib.rs", rust_fn("long", 90))
    assert run(tmp_path, "--known", str(known)) == 0, "shrunk passes"
    assert "fn shrank: src/lib.rs::long from 102 to 92" in capsys.readouterr().out

    write(tmp_path, "src/lib.rs", rust_fn("long", 101))
    assert run(tmp_path, "--known", str(known)) == 1, "grown fails"
    assert "fn offender grew: src/lib.rs::long from 102 to 103" in capsys.readouterr().err


def test_a_name_defined_twice_pairs_largest_first(tmp_path, capsys):
    impls = "impl A {\n" + rust_fn("new", 90, "    ") + "}\nimpl B {\n" + rust_fn("new", 85, "    ") + "}\n"
    write(tmp_path, "src/lib.rs", impls)
    known = tmp_path / "known.txt"
    assert run(tmp_path, "--known", str(known), "--write-known") == 0
    assert run(tmp_path, "--known", str(known)) == 0
    # A third long `new` in the same file is a new offender, though the name is known.
    write(tmp_path, "src/lib.rs", impls + "impl C {\n" + rust_fn("new", 81, "    ") + "}\n")
    assert run(tmp_path, "--known", str(known)) == 1
    assert "new fn offender: src/lib.rs::new at 83" in capsys.readouterr().err


def test_help_describes_the_kinds(capsys):
    try:
        house.main(["--help"])
    except SystemExit as e:
        assert e.code == 0
    out = capsys.readouterr().out
    assert all(kind in out for kind in ["readme", "fn", "file", "ref", "--write-known"])
