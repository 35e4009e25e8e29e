"""TK-STGN and the comparison models, datasets from recordings, training, evaluation and serving.

    glh train --data recordings/ --model tk-stgn --out tk-stgn.pt && glh infer --checkpoint tk-stgn.pt

    graph.py       shift operator S = D^-1/2 A D^-1/2 (no self loops by default)
    model.py       TKSTGNConfig + TK-STGN, TK-GCN, T-GCN, K-GCN, Modified ACT
    dataset.py     Episode, windows, S-Time steady labels, episode split, normalisation
    checkpoint.py  weights + config + normalisation + provenance; CheckpointError
    train.py       `glh train` (Adam, ω_p-weighted MSE + steady BCE, early stopping, DDP via torchrun)
    evaluate.py    `glh eval` against the repeat-last baseline
    fast.py        Predictor: eager torch / ONNX Runtime / hybrid
    serve.py       `glh infer` over Zenoh
    bench.py       `glh bench inference`
"""
