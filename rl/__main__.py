"""``python -m rl train ...`` (= ``kungfubot train``), ``python -m rl export RUN --out FILE.pt``
and ``python -m rl export-onnx RUN --out FILE.onnx``."""

import argparse
import sys

from rl.train import main as train_main


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["export"]:
        from rl.policy import export_policy

        parser = argparse.ArgumentParser(prog="python -m rl export")
        parser.add_argument("run", help="a kungfubot train output folder or model.pt")
        parser.add_argument("--out", required=True, help="e.g. assets/policies/NAME/model.pt")
        args = parser.parse_args(argv[1:])
        print(f"wrote {export_policy(args.run, args.out)}")
        return 0
    if argv[:1] == ["export-onnx"]:
        from rl.policy import export_onnx

        parser = argparse.ArgumentParser(prog="python -m rl export-onnx")
        parser.add_argument("run", help="a kungfubot train output folder or model.pt")
        parser.add_argument("--out", required=True, help="FILE.onnx (FILE.json gets the observation layout)")
        args = parser.parse_args(argv[1:])
        print(f"wrote {export_onnx(args.run, args.out)} and its .json layout")
        return 0
    if argv[:1] == ["train"]:
        argv = argv[1:]
    return train_main(argv)


if __name__ == "__main__":
    sys.exit(main())
