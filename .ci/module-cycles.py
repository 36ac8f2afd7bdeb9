#!/usr/bin/env python3
"""Fails when the modules of a workspace crate import each other in a cycle.

For each crate named in the workspace's members (or given as folders on the command line),
the module tree is read from its `lib.rs` and `main.rs` through `mod NAME;` declarations,
and every `crate::...`, `super::...` and `self::...` path in a module's code (in `use`
declarations and in expressions alike) is an edge from that module to the deepest module
the path names. A module's own descendants and ancestors are not edges (a parent holds its
children; a child that names its parent names the place it lives in), and neither is the
code of a `#[cfg(test)]` module. A cycle is then two or more modules that each reach the
next: `config -> sweep::spec -> config`. Standard library only; prints every cycle it
finds, one per strongly connected group, and exits 1 if there is any.
"""

import re
import sys
from pathlib import Path

IDENT = r"[A-Za-z_][A-Za-z0-9_]*"
MOD_DECL = re.compile(r"^\s*(?:pub(?:\([^)]*\))?\s+)?mod\s+(" + IDENT + r")\s*;", re.M)
PATH_ATTR = re.compile(r'#\[path\s*=\s*"([^"]+)"\]\s*(?:pub(?:\([^)]*\))?\s+)?mod\s+(' + IDENT + r")\s*;")
USE = re.compile(r"\buse\s+([^;]+);", re.S)
INLINE = re.compile(r"\b(crate|super|self)((?:\s*::\s*" + IDENT + r")+)")


def strip(text):
    """The text without comments, string and char literals (each replaced by a space)."""
    out, i, n = [], 0, len(text)
    while i < n:
        c = text[i]
        if text.startswith("//", i):
            j = text.find("\n", i)
            i = n if j < 0 else j
        elif text.startswith("/*", i):
            depth, i = 1, i + 2
            while i < n and depth:
                if text.startswith("/*", i):
                    depth, i = depth + 1, i + 2
                elif text.startswith("*/", i):
                    depth, i = depth - 1, i + 2
                else:
                    i += 1
            out.append(" ")
        elif c == "r" and re.match(r'r#*"', text[i:]) and (i == 0 or not (text[i - 1].isalnum() or text[i - 1] == "_")):
            hashes = re.match(r"r(#*)\"", text[i:]).group(1)
            end = text.find('"' + hashes, i + 2 + len(hashes))
            i = n if end < 0 else end + 1 + len(hashes)
            out.append(" ")
        elif c == '"':
            i += 1
            while i < n and text[i] != '"':
                i += 2 if text[i] == "\\" else 1
            i += 1
            out.append(" ")
        elif c == "'" and re.match(r"'(\\.|[^\\'])'", text[i:i + 4] or ""):
            m = re.match(r"'(\\.|[^\\'])'", text[i:])
            i += len(m.group(0))
            out.append(" ")
        else:
            out.append(c)
            i += 1
    return "".join(out)


def without_test_modules(text):
    """`text` with the bodies of `#[cfg(test)] mod NAME { ... }` blanked out."""
    pattern = re.compile(r"#\[cfg\(test\)\]\s*(?:pub(?:\([^)]*\))?\s+)?mod\s+" + IDENT + r"\s*\{")
    while True:
        m = pattern.search(text)
        if not m:
            return text
        depth, i = 1, m.end()
        while i < len(text) and depth:
            depth += {"{": 1, "}": -1}.get(text[i], 0)
            i += 1
        text = text[: m.start()] + " " + text[i:]


def expand(tree):
    """The paths a `use` tree names: `a::{b, c::{d, e}}` -> a::b, a::c::d, a::c::e."""
    tree = re.sub(r"\s+", "", tree)
    tree = re.sub(r"\bas" + IDENT, "", tree)
    m = re.match(r"^(.*?)\{(.*)\}$", tree)
    if not m:
        return [tree]
    prefix, inner = m.group(1), m.group(2)
    parts, depth, start = [], 0, 0
    for i, c in enumerate(inner):
        if c == "{":
            depth += 1
        elif c == "}":
            depth -= 1
        elif c == "," and depth == 0:
            parts.append(inner[start:i])
            start = i + 1
    parts.append(inner[start:])
    return [p for part in parts if part for p in expand(prefix + part)]


def modules(root_file):
    """Module path (a tuple) -> its file, from the crate root down through `mod NAME;`."""
    found = {}

    def visit(path, file, is_dir_owner):
        found[path] = file
        text = strip(file.read_text(encoding="utf-8"))
        here = file.parent if is_dir_owner else file.parent / file.stem
        explicit = {name: rel for rel, name in PATH_ATTR.findall(text)}
        for name in MOD_DECL.findall(text):
            if name in explicit:
                child = file.parent / explicit[name]
                visit(path + (name,), child, child.name == "mod.rs")
                continue
            flat, nested = here / f"{name}.rs", here / name / "mod.rs"
            if flat.is_file():
                visit(path + (name,), flat, False)
            elif nested.is_file():
                visit(path + (name,), nested, True)

    visit((), root_file, True)
    return found


def edges(mods):
    """Module -> the modules its code names, outside its own line of descent."""
    graph = {m: set() for m in mods}
    for mod, file in mods.items():
        text = without_test_modules(strip(file.read_text(encoding="utf-8")))
        paths = [p for tree in USE.findall(text) for p in expand(tree)]
        paths += [m.group(1) + re.sub(r"\s+", "", m.group(2)) for m in INLINE.finditer(text)]
        for p in paths:
            segs = [s for s in p.split("::") if s]
            if not segs or segs[0] not in ("crate", "super", "self"):
                continue
            if segs[0] == "crate":
                base, rest = (), segs[1:]
            else:
                base, rest = mod, segs
                while rest and rest[0] in ("super", "self"):
                    if rest[0] == "super":
                        base = base[:-1]
                    rest = rest[1:]
            target = base
            for s in rest:
                if target + (s,) in mods:
                    target = target + (s,)
                else:
                    break
            related = target[: len(mod)] == mod or mod[: len(target)] == target
            if not related:
                graph[mod].add(target)
    return graph


def cycles(graph):
    """One cycle per strongly connected group of two or more modules (Tarjan)."""
    index, low, stack, on, groups, counter = {}, {}, [], set(), [], [0]

    def connect(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = set()
            while True:
                w = stack.pop()
                on.discard(w)
                group.add(w)
                if w == v:
                    break
            if len(group) > 1:
                groups.append(group)

    sys.setrecursionlimit(10000)
    for v in sorted(graph):
        if v not in index:
            connect(v)
    out = []
    for group in groups:
        start = min(group)
        # The shortest way back to `start` inside the group, by breadth-first search.
        prev, frontier = {start: None}, [start]
        while frontier:
            nxt = []
            for v in frontier:
                for w in sorted(graph[v]):
                    if w == start:
                        path = [v]
                        while prev[path[-1]] is not None:
                            path.append(prev[path[-1]])
                        out.append(list(reversed(path)) + [start])
                        frontier, nxt = [], []
                        break
                    if w in group and w not in prev:
                        prev[w] = v
                        nxt.append(w)
                else:
                    continue
                break
            frontier = nxt
    return out


def crates(workspace):
    """The folders of the workspace's members, from its Cargo.toml."""
    text = (workspace / "Cargo.toml").read_text(encoding="utf-8")
    m = re.search(r"^members\s*=\s*\[(.*?)\]", text, re.M | re.S)
    return [workspace / p for p in re.findall(r'"([^"]+)"', m.group(1))] if m else [workspace]


def name(mod):
    return "::".join(mod) or "crate"


def roots(folder):
    """The crate roots of the package in `folder`: its `[lib]` and `[[bin]]` paths, or the
    default `src/lib.rs` and `src/main.rs`."""
    found = []
    manifest = folder / "Cargo.toml"
    if manifest.is_file():
        text = manifest.read_text(encoding="utf-8")
        for section in re.finditer(r"^\[\[?(lib|bin)\]\]?\s*$(.*?)(?=^\[|\Z)", text, re.M | re.S):
            m = re.search(r'^path\s*=\s*"([^"]+)"', section.group(2), re.M)
            if m:
                found.append(folder / m.group(1))
    found += [folder / "src/lib.rs", folder / "src/main.rs"]
    seen = []
    for f in found:
        if f.is_file() and f.resolve() not in [s.resolve() for s in seen]:
            seen.append(f)
    return seen


def main(args):
    workspace = Path.cwd()
    folders = [Path(a) for a in args] or crates(Path(__file__).resolve().parent.parent)
    broken = False
    for folder in folders:
        for root in roots(folder):
            for cycle in cycles(edges(modules(root))):
                broken = True
                try:
                    where = root.resolve().relative_to(workspace.resolve())
                except ValueError:
                    where = root
                print(f"module cycle in {where}: " + " -> ".join(map(name, cycle)))
    return 1 if broken else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
