"""Where a training run may go, named once for the trainer and every command that trains (torch-free)."""

#: ``auto``: CUDA when available (not under torchrun), else the CPU; ``cpu``; ``cuda``.
DEVICES = ("auto", "cpu", "cuda")
#: The ``--device`` help text of the commands that train.
DEVICE_HELP = "where to train: auto (CUDA when available, else CPU; the default), cpu (force), cuda"
