"""``appmap export-truth LOG -o truth.tum``: the log's ground truth in the TUM format, for evo
(``evo_ape tum truth.tum estimate.tum -as``)."""

from __future__ import annotations

import click

from appmap.cli.options import check_writable, handle_errors

__all__ = ["command"]


@click.command("export-truth")
@click.argument("log_path", metavar="LOG", type=click.Path())
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False),
              help="The TUM file: stamp_s x y z qx qy qz qw a line (metres; z 0, the "
                   "quaternion the yaw about +z).")
@click.option("--truth-topic", help="Ground-truth PoseStamped topic (found by type when "
              "omitted).")
@handle_errors
def command(log_path: str, output: str, truth_topic: str | None) -> None:
    """Write the ground truth of LOG (every sample of its PoseStamped topic) as a TUM
    trajectory, the format evo reads."""
    check_writable(output, "trajectory")
    from appmap.log.truth import read_truth
    from appmap.trajectory import write_tum
    samples = read_truth(log_path, truth_topic)
    written = write_tum(output, samples)
    click.echo(f"wrote {output}: {written} poses of the ground truth")
