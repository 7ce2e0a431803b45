#!/usr/bin/env python3
"""Lists the Rust functions over N lines (default 100) under the given directories (default
crates fuzz), longest first. A function whose line before its `fn` (or its attributes and doc
comments) holds a comment with "long:" gives its reason there, and is listed as excused.
Exit 1 when an unexcused one is found. Usage: scripts/long-functions.py [N] [DIR ...]"""
import os, re, sys

limit = int(sys.argv[1]) if len(sys.argv) > 1 and sys.argv[1].isdigit() else 100
dirs = [a for a in sys.argv[1:] if not a.isdigit()] or ["crates", "fuzz"]
FN = re.compile(r"\s*(pub(\([\w:]+\))?\s+)?(async\s+)?(unsafe\s+)?(const\s+)?fn\s+(\w+)")

def code(line):
    line = re.sub(r'"(\\.|[^"\\])*"', '""', line)
    line = re.sub(r"'(\\.|[^'\\])'", "''", line)
    return line.split("//")[0]

def excused(lines, i):
    j = i - 1
    while j >= 0 and (lines[j].strip().startswith(("#[", "///", "//")) or not lines[j].strip()):
        if "long:" in lines[j]:
            return True
        j -= 1
    return False

found = []
for d in dirs:
    for root, _, files in os.walk(d):
        if "target" in root.split(os.sep):
            continue
        for f in sorted(files):
            if not f.endswith(".rs"):
                continue
            path = os.path.join(root, f)
            lines = open(path, encoding="utf-8").read().split("\n")
            for i, line in enumerate(lines):
                m = FN.match(line)
                if not m:
                    continue
                depth, opened, j = 0, False, i
                while j < len(lines):
                    c = code(lines[j])
                    for ch in c:
                        if ch == "{":
                            depth, opened = depth + 1, True
                        elif ch == "}":
                            depth -= 1
                    if (opened and depth <= 0) or (not opened and c.rstrip().endswith(";")):
                        break
                    j += 1
                n = j - i + 1
                if opened and n > limit:
                    found.append((n, path, i + 1, m.group(6), excused(lines, i)))
bad = 0
for n, path, line, name, ok in sorted(found, reverse=True):
    print(f"{n:5} {path}:{line} {name}{'  (excused: see the comment above it)' if ok else ''}")
    bad += not ok
print(f"{len(found)} functions over {limit} lines, {bad} without a written reason")
sys.exit(1 if bad else 0)
