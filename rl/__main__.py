"""``python -m rl train ...`` (= ``kungfubot train``), ``python -m rl export RUN --out FILE.pt``
and ``python -m rl export-onnx RUN --out FILE.onnx`` (FILE.json gets the observation layout)."""

import argparse
import sys

from rl.train import main as train_main


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] in (["export"], ["export-onnx"]):
        from rl.policy import export_onnx, export_policy

        export = export_onnx if argv[0] == "export-onnx" else export_policy
        parser = argparse.ArgumentParser(prog=f"python -m rl {argv[0]}")
        parser.add_argument("run", help="a kungfubot train output folder or model.pt")
        parser.add_argument("--out", required=True, help="the exported file")
        args = parser.parse_args(argv[1:])
        print(f"wrote {export(args.run, args.out)}")
        return 0
    if argv[:1] == ["train"]:
        argv = argv[1:]
    return train_main(argv)


if __name__ == "__main__":
    sys.exit(main())
