#!/usr/bin/env python3
# Writes (or rewrites) the "Contents" list of a long doc from its ## and ### headings, with
# GitHub's anchors (lower case; letters, digits, spaces, hyphens and underscores kept; spaces
# to hyphens; repeats numbered). Usage: python3 docs/contents.py docs/dem.md
import re, sys
p = sys.argv[1]
text = open(p).read()
lines = text.split('\n')
start = '<!-- contents: made from the headings by docs/contents.py; rerun it after adding a section -->'
end = '<!-- end of contents -->'
if start in text:
    a = lines.index(start); b = lines.index(end)
    del lines[a:b + 2]
out, seen, incode = [], {}, False
for l in lines:
    if l.startswith('```'):
        incode = not incode; continue
    if incode: continue
    m = re.match(r'^(##+) (.*)', l)
    if not m: continue
    lvl, t = len(m.group(1)), m.group(2).strip()
    slug = re.sub(r'[^\w\- ]', '', t.lower()).replace(' ', '-')
    n = seen.get(slug)
    seen[slug] = 0 if n is None else n + 1
    if n is not None: slug = f"{slug}-{n + 1}"
    out.append('  ' * (lvl - 2) + f"- [{t}](#{slug})")
i = next(k for k, l in enumerate(lines) if l.startswith('## '))
block = [start, '## Contents', ''] + out + ['', end, '']
# The block's own heading must not enter the list: it is written after the list is made.
lines[i:i] = block
open(p, 'w').write('\n'.join(lines))
