#!/usr/bin/env python3
"""Module dependency circles of one crate, from its source.

    scripts/module_cycles.py CRATE_ROOT_FILE [NAME]

Reads the crate's module tree from CRATE_ROOT_FILE (`src/lib.rs`, `src/main.rs`, ...)
through its `mod NAME;` declarations (a `#[cfg(test)]` module and everything inside one
is left out: tests may look at anything). A module depends on another when it names a
path into it: in a `use` (use trees expanded) or anywhere in its code (`crate::a::b`,
`super::x`, `self::y`), resolved to the deepest module the path reaches, following
`pub use` re-exports to the module that defines the item. A path from a module into one
of its own ancestors (`use super::Item` in a child) is the module tree, not a
dependency, and is not counted. Prints each circle (a strongly connected set of modules)
with the edges inside it; exit 1 when there is one, 0 when there is none.
"""

import os
import re
import sys


def strip(src):
    """The code without comments, string and char literals."""
    src = re.sub(r"//[^\n]*", "", src)
    src = re.sub(r"/\*.*?\*/", "", src, flags=re.S)
    src = re.sub(r"'(\\.|[^\\'])'", "' '", src)
    src = re.sub(r'r(#+)".*?"\1', '""', src, flags=re.S)
    src = re.sub(r'"(\\.|[^"\\])*"', '""', src, flags=re.S)
    return src


def drop_test_items(src):
    """The code without `#[cfg(test)]` modules and items."""
    while True:
        m = re.search(r"#\[cfg\(test\)\]\s*(pub(\([^)]*\))?\s+)?mod\s+\w+\s*(\{|;)", src)
        if not m:
            return src
        if m.group(3) == ";":
            src = src[: m.start()] + src[m.end():]
            continue
        i, depth = m.end(), 1
        while depth and i < len(src):
            depth += {"{": 1, "}": -1}.get(src[i], 0)
            i += 1
        src = src[: m.start()] + src[i:]


def modules(root_file):
    """Module path -> (file, code) for the crate whose root is `root_file`."""
    out = {}

    def visit(path, file, own_dir):
        code = drop_test_items(strip(open(file).read()))
        out[path] = (file, code)
        for m in re.finditer(r"(?:^|[;}\s])(?:pub(?:\([^)]*\))?\s+)?mod\s+(\w+)\s*;", code):
            name = m.group(1)
            for cand in (os.path.join(own_dir, name + ".rs"), os.path.join(own_dir, name, "mod.rs")):
                if os.path.exists(cand):
                    sub_dir = os.path.join(own_dir, name)
                    visit(path + (name,), cand, sub_dir)
                    break

    base = os.path.basename(root_file)
    here = os.path.dirname(root_file)
    stem = base[:-3]
    own_dir = here if base in ("lib.rs", "main.rs", "mod.rs") else os.path.join(here, stem)
    visit((), root_file, own_dir)
    return out


def expand(tree):
    """`a::{b, c::{d, e}}` -> [`a::b`, `a::c::d`, `a::c::e`]."""
    tree = tree.strip()
    if "{" not in tree:
        return [tree]
    i = tree.index("{")
    pre, inner = tree[:i], tree[i + 1: tree.rindex("}")]
    parts, depth, cur = [], 0, ""
    for c in inner:
        depth += {"{": 1, "}": -1}.get(c, 0)
        if c == "," and depth == 0:
            parts.append(cur)
            cur = ""
        else:
            cur += c
    parts.append(cur)
    return [pre + e for p in parts if p.strip() for e in expand(p)]


def main():
    root_file = sys.argv[1]
    name = sys.argv[2] if len(sys.argv) > 2 else root_file
    mods = modules(root_file)
    reexports = {}
    for mp, (_, code) in mods.items():
        for m in re.finditer(r"\bpub(?:\([^)]*\))?\s+use\s+([^;]+);", code):
            for e in expand(m.group(1).replace("\n", " ")):
                last = e.split("::")[-1].strip()
                if " as " in last:
                    last = last.split(" as ")[1].strip()
                reexports[(mp, last)] = e

    def resolve(cur, path, depth=0):
        segs = [re.sub(r"\s+as\s+\w+$", "", s.strip()) for s in path.split("::")]
        if segs[0] == "crate":
            base, segs = (), segs[1:]
        elif segs[0] == "super":
            base = cur
            while segs and segs[0] == "super":
                base, segs = base[:-1], segs[1:]
        elif segs[0] == "self":
            base, segs = cur, segs[1:]
        else:
            return None
        best = base if base in mods else None
        full = base
        for s in segs:
            nxt = full + (s,)
            if nxt in mods:
                best = full = nxt
                continue
            if (full, s) in reexports and depth < 8:
                r = resolve(full, reexports[(full, s)], depth + 1)
                if r is not None:
                    best = r
            break
        return best

    graph = {mp: set() for mp in mods}
    for mp, (_, code) in mods.items():
        paths = []
        for m in re.finditer(r"\buse\s+([^;]+);", code):
            paths += expand(m.group(1).replace("\n", " "))
        paths += re.findall(r"\b((?:crate|super|self)(?:::\w+)+)", code)
        for p in paths:
            t = resolve(mp, p)
            if t is None or t == mp or mp[: len(t)] == t:
                continue  # itself, or an ancestor: the module tree
            graph[mp].add(t)

    # Tarjan's strongly connected components.
    index, low, stack, on, circles = {}, {}, [], set(), []
    counter = [0]
    sys.setrecursionlimit(10000)

    def connect(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                circles.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            connect(v)

    def show(m):
        return "::".join(("crate",) + m)

    edges = sum(len(v) for v in graph.values())
    if not circles:
        print(f"no circle: {name} ({len(mods)} modules, {edges} dependencies)")
        return 0
    for comp in circles:
        inside = set(comp)
        print(f"CIRCLE in {name}: {', '.join(show(m) for m in comp)}")
        for a in comp:
            for b in sorted(graph[a]):
                if b in inside:
                    print(f"    {show(a)} -> {show(b)}  ({mods[a][0]})")
    return 1


if __name__ == "__main__":
    sys.exit(main())
