#!/usr/bin/env python3
"""Checks the relative links of README.md and docs/*.md: [text](target#anchor) and
<img src="...">, against files and GitHub-style heading anchors. Exit 1 on a broken one."""
import os, re, sys, glob

root = sys.argv[1] if len(sys.argv) > 1 else "."
files = [os.path.join(root, "README.md")] + sorted(glob.glob(os.path.join(root, "docs", "*.md")))

def strip_code(text):
    # fenced blocks and inline code are not links
    text = re.sub(r"```.*?```", "", text, flags=re.S)
    return re.sub(r"`[^`\n]*`", "", text)

def anchors(path):
    out, seen = set(), {}
    in_fence = False
    for line in open(path, encoding="utf-8"):
        if line.startswith("```"):
            in_fence = not in_fence
            continue
        m = None if in_fence else re.match(r"^(#{1,6})\s+(.*?)\s*#*\s*$", line)
        if not m:
            continue
        h = m.group(2)
        h = re.sub(r"`([^`]*)`", r"\1", h)               # code spans keep their text
        h = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", h)   # links keep their text
        h = h.strip().lower()
        h = re.sub(r"[^\w\- ]", "", h)                    # drop punctuation (keep _ and -)
        h = h.replace(" ", "-")
        n = seen.get(h, 0)
        seen[h] = n + 1
        out.add(h if n == 0 else f"{h}-{n}")
    return out

bad = 0
count = 0
for f in files:
    text = strip_code(open(f, encoding="utf-8").read())
    targets = re.findall(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)", text)
    targets += re.findall(r"<img[^>]*\ssrc=\"([^\"]+)\"", text)
    for t in targets:
        if re.match(r"^[a-z]+://", t) or t.startswith("mailto:"):
            continue
        count += 1
        path, _, anchor = t.partition("#")
        dest = os.path.normpath(os.path.join(os.path.dirname(f), path)) if path else f
        if not os.path.exists(dest):
            print(f"{os.path.relpath(f, root)}: {t}: no such file {os.path.relpath(dest, root)}")
            bad += 1
            continue
        if anchor:
            if not dest.endswith(".md") or os.path.isdir(dest):
                print(f"{os.path.relpath(f, root)}: {t}: anchor on a non-markdown target")
                bad += 1
            elif anchor not in anchors(dest):
                print(f"{os.path.relpath(f, root)}: {t}: no heading #{anchor} in {os.path.relpath(dest, root)}")
                bad += 1
print(f"{count} relative links checked in {len(files)} files, {bad} broken")
sys.exit(1 if bad else 0)
