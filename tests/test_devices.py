"""Device and accelerator names are checked before work starts: one line saying what is wrong."""

from __future__ import annotations

import pytest
import torch

from fvitgrasp.devices import check_accelerator, check_device


def test_cpu_is_fine():
    assert check_device("cpu") == "cpu" and check_accelerator("cpu") == "cpu" and check_accelerator("auto") == "auto"


@pytest.mark.parametrize("name, match", [("banana", "is not a torch device"), ("tpu", "is not a torch device"),
                                         ("meta", "runs on cpu, cuda or mps")])
def test_unknown_devices(name, match):
    with pytest.raises(ValueError, match=match):
        check_device(name)


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a GPU")
def test_cuda_without_a_gpu():
    with pytest.raises(ValueError, match="--device cuda: this machine has no CUDA GPU"):
        check_device("cuda")
    with pytest.raises(ValueError, match="--accelerator gpu: cuda: this machine has no CUDA GPU"):
        check_accelerator("gpu")


def test_bad_accelerators():
    with pytest.raises(ValueError, match="expected one of auto, cpu"):
        check_accelerator("banana")
    with pytest.raises(ValueError, match="not set up for TPUs"):
        check_accelerator("tpu")


@pytest.mark.parametrize("argv, words", [
    (["benchmark", "--threads", "0"], "--threads must be >= 1, found 0"),
    (["benchmark", "--device", "tpu"], "--device 'tpu' is not a torch device"),
    (["predict", "drake-bin", "x.png", "--device", "banana"], "--device 'banana' is not a torch device"),
])
def test_cli_device_errors_are_one_line(argv, words, capsys):
    from fvitgrasp.cli.main import main

    assert main(argv) == 1
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err
