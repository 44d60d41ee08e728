"""Training and export of the bundled models (optional extra: ``pip install -e .[train]``).

``python -m segmentation.training.train_segformer`` and ``python -m segmentation.training.train_masks`` train on
frames of the randomised synthetic scenes; ``python -m segmentation.training.export`` writes the ONNX files to
``segmentation/models/``; ``export_real.py`` exports real FastSAM and SegFormer checkpoints to the same layouts,
without the rest of the project's stack (``onnx_export.py`` holds what both exporters share).
"""
