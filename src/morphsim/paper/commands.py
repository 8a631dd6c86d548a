"""The report's step-response section: `scenarios/commands.toml`'s climbs and speed change
before, during and after the morph, flown by the four laws with command shaping, and their
verdicts."""

from __future__ import annotations

from morphsim.analysis.metrics import command_verdicts
from morphsim.analysis.step_responses import FIGURE, commanded_channel, step_response_lines
from morphsim.control.registry import LAWS
from morphsim.paper.verdicts import Verdict

__all__ = ["COMMANDS_CASE", "command_lines", "command_report_verdicts"]

#: The scenario the section flies.
COMMANDS_CASE = "commands"


def command_lines(results: dict[str, list[dict]]) -> list[str]:
    """The section: the limits, each run's step-response figures, the figure."""
    records = results.get(COMMANDS_CASE) or []
    body = step_response_lines(records, f"{COMMANDS_CASE}/figures/{FIGURE}")
    if not body:
        return []
    return [
        "## Reference commands: climbs and a speed change before, during and after the morph",
        "",
        f"`scenarios/{COMMANDS_CASE}.toml`: +50 m at (0, 0.8) before the morph, +50 m and",
        "+5 m/s at (1, 0) after it, and a 5 m/s climb for the 10 s of the morph, each through",
        "the ReferenceCommand FMU. Each law flies the command through its command shaping (a",
        "quintic transition as long as the actuators' margins need, and the model-following",
        "feedforward; docs/controller_design.md); its feedback is the paper's.",
        "",
        *body,
    ]


def command_report_verdicts(results: dict[str, list[dict]]) -> list[Verdict]:
    """Every commanded run completes and settles; the laws with integral action meet the
    overshoot, steady-state-error and settling limits on every command."""
    records = results.get(COMMANDS_CASE) or []
    if not records:
        return []
    # A commanded run that does not settle fails (runner), so "ok" and commanded is settled.
    settled = [r for r in records if r["status"] == "ok"
               and commanded_channel(r.get("metrics")) is not None]  # fmt: skip
    judged = [r for r in settled if LAWS[r["controller"]].integral_action]
    misses = [f"{r['name']}: {'; '.join(command_verdicts(r['metrics']))}" for r in judged
              if command_verdicts(r["metrics"])]  # fmt: skip
    laws = ", ".join(law.display_name for law in LAWS.values() if law.integral_action)
    integral = sum(LAWS[r["controller"]].integral_action for r in records)
    return [
        Verdict(
            "reference commands: every run settles to its command",
            f"{len(records)} of {len(records)} runs",
            f"{len(settled)} of {len(records)}",
            len(settled) == len(records),
            "each channel's largest command settles into its band of 2 % of the step",
        ),
        Verdict(
            f"reference commands: {laws} within the step-response limits",
            "overshoot <= 10 %, steady-state error <= 1 %, altitude settling <= 20 s",
            f"{len(judged) - len(misses)} of {integral} runs",
            not misses and len(judged) == integral,
            "; ".join(misses) or "the transitions keep to a share of each actuator's margin",
        ),
    ]
