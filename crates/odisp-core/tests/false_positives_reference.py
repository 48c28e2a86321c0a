#!/usr/bin/env python3
"""Independent reference for `odisp eval`'s false-positive kinds (duplicate, wrong_class, mislocalised,
background): VOC greedy matching per class, then the same precedence, from a detections file and
a dataset's Annotations/ folder. Usage: false_positives_reference.py DETS.json DATA/Annotations
Compare with `odisp eval --data DATA --split S --detections DETS.json --json` (tp, fp, false_positives)."""
import json, os, sys, xml.etree.ElementTree as ET
det = json.load(open(sys.argv[1])); ann = sys.argv[2]
def iou(a, b):
    ix = max(0, min(a[2], b[2]) - max(a[0], b[0])); iy = max(0, min(a[3], b[3]) - max(a[1], b[1])); i=ix*iy
    u = (a[2]-a[0])*(a[3]-a[1]) + (b[2]-b[0])*(b[3]-b[1]) - i; return i / u if u > 0 else 0
k = dict(duplicate=0, wrong_class=0, mislocalised=0, background=0); tp = 0
for im in det['images']:
    gts = [(o.find('name').text, [float(o.find('bndbox').find(t).text) - (1 if t in ('xmin','ymin') else 0) for t in ('xmin','ymin','xmax','ymax')], o.find('difficult').text == '1') for o in ET.parse(os.path.join(ann, im['id'] + '.xml')).findall('object')]
    for c in set(d['class'] for d in im['detections']):
        used = set()
        for d in sorted([d for d in im['detections'] if d['class'] == c], key=lambda d: -d['score']):
            cand = [(iou(d['left'], g[1]), i) for i, g in enumerate(gts) if g[0] == c]
            bi, g = max(cand) if cand else (-1, None)
            if bi >= 0.5 and gts[g][2]: continue
            if bi >= 0.5 and g not in used:
                used.add(g)
                if d['score'] >= 0.5: tp += 1
                continue
            if d['score'] < 0.5: continue
            if bi >= 0.5: k['duplicate'] += 1
            elif any(g[0] != c and iou(d['left'], g[1]) >= 0.5 for g in gts): k['wrong_class'] += 1
            elif bi >= 0.1: k['mislocalised'] += 1
            else: k['background'] += 1
print(tp, sum(k.values()), k)
