#!/usr/bin/env python3
"""Compares colmin-local with llama.cpp (through llama-cpp-python) on one GGUF model.

    cargo build --release --examples    # or the test build: cargo test --workspace --no-run
    PY=/path/to/venv/bin/python   # with llama-cpp-python installed
    $PY scripts/compare-llamacpp.py MODEL.gguf [--dense] [--ids=2,105,2364]

Runs target/{release,debug}/examples/logits on the model (colmin's token ids of a few texts, and of a
chat prompt its top-10 next-token logits and a 20-token greedy continuation), does the same
with llama.cpp, and prints: whether every text's ids are the same, the chat prompt's ids, the
top-5 of both and the largest difference of their logits, and how many greedy tokens agree.
Exits 1 when token ids or the top-5 differ. With `--ids=...` it also compares the logits after
every prefix of those token ids (one token alone: no attention over others, no rotation), to
find where the two part.
"""
import json
import os
import subprocess
import sys

import numpy as np
from llama_cpp import Llama


def last_logits(llm):
    """The logits after the last token evaluated (llama.cpp's own buffer: llama-cpp-python only
    copies them into `scores` with logits_all)."""
    return np.ctypeslib.as_array(llm._ctx.get_logits(), shape=(llm.n_vocab(),)).copy()


def main():
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    if not args:
        sys.exit(__doc__)
    path = args[0]
    flags = [a for a in sys.argv[1:] if a.startswith("--")]
    exe = next((e for e in ["target/release/examples/logits", "target/debug/examples/logits"] if os.path.exists(e)), None)
    if exe is None:
        sys.exit("build the example first: cargo build --release --examples (or cargo test --workspace --no-run)")
    ours = json.loads(subprocess.check_output([exe, path, *flags]))
    llm = Llama(model_path=path, n_ctx=2048, logits_all=False, verbose=False, n_threads=2)
    ok = True

    print(f"model: {path} (colmin template: {ours['template']})")
    for t in ours["texts"]:
        theirs = llm.tokenize(t["text"].encode(), add_bos=False, special=False)
        same = theirs == t["ids"]
        ok &= same
        print(f"  text ids {'same' if same else 'DIFFER'} ({len(theirs)} tokens): {t['text']!r}")
        if not same:
            print(f"    colmin   {t['ids']}\n    llama.cpp {theirs}")

    theirs_prompt = llm.tokenize(ours["prompt_text"].encode(), add_bos=False, special=True)
    same = theirs_prompt == ours["prompt_ids"]
    ok &= same
    print(f"  chat prompt ids {'same' if same else 'DIFFER'} ({len(theirs_prompt)} tokens)")
    if not same:
        print(f"    colmin   {ours['prompt_ids']}\n    llama.cpp {theirs_prompt}")

    llm.reset()
    llm.eval(ours["prompt_ids"])
    logits = [float(x) for x in last_logits(llm)]
    order = sorted(range(len(logits)), key=lambda i: -logits[i])
    their_top = [(i, logits[i]) for i in order[:10]]
    our_top = [(i, v) for i, v in ours["top"]]
    same_top5 = [i for i, _ in our_top[:5]] == [i for i, _ in their_top[:5]]
    ok &= same_top5
    diffs = [abs(v - logits[i]) for i, v in our_top]
    print(f"  top-5 {'same' if same_top5 else 'DIFFER'}; largest logit difference over our top-10: {max(diffs):.4f}")
    for (a, va), (b, vb) in zip(our_top[:5], their_top[:5]):
        print(f"    colmin {a:>7} {va:9.4f} {llm.detokenize([a]).decode(errors='replace')!r:14}"
              f" llama.cpp {b:>7} {vb:9.4f} {llm.detokenize([b]).decode(errors='replace')!r}")

    greedy = []
    for _ in range(len(ours["greedy"])):
        nxt = int(last_logits(llm).argmax())
        greedy.append(nxt)
        llm.eval([nxt])
    agree = next((k for k, (a, b) in enumerate(zip(greedy, ours["greedy"])) if a != b), len(greedy))
    print(f"  greedy: first {agree} of {len(greedy)} tokens the same")
    for p in ours.get("prefixes", []):
        llm.reset()
        llm.eval(p["ids"])
        theirs = last_logits(llm)
        pairs = [(v, float(theirs[i])) for i, v in p["top"]]
        ratio = pairs[0][0] / pairs[0][1] if pairs[0][1] else float("nan")
        worst = max(abs(a - b) for a, b in pairs)
        print(f"  after {len(p['ids'])} ids: top logit {pairs[0][0]:.4f} against {pairs[0][1]:.4f}"
              f" (ratio {ratio:.4f}), largest difference over the top-10 {worst:.4f}")
    print(f"    colmin    {ours['greedy_text']!r}")
    print(f"    llama.cpp {llm.detokenize(greedy).decode(errors='replace')!r}")
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
