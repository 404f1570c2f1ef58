"""Prompt texts: templates in prompts/*.md filled with the env card, the robot card, the constraints and the report.

Plain functions with no MCP in them, so the agent layer and tests can render the same texts.
"""

from __future__ import annotations


import functools
import re
from pathlib import Path
from string import Template

from roboscribe_mcp.errors import UnknownConstraintSection
from roboscribe_mcp.models.common import DEFAULT_ROBOT, SUPPORTED_ROBOTS
from roboscribe_mcp.models.env import EnvCard
from roboscribe_mcp.paths import resources_dir
from roboscribe_mcp.sim import robot_cards, robot_text
from roboscribe_mcp.sim.policy_files import policy_constants

PROMPTS_DIR = Path(__file__).resolve().parent / "prompts"


@functools.cache
def _template(name: str) -> Template:
    return Template((PROMPTS_DIR / f"{name}.md").read_text(encoding="utf-8"))


def render(name: str, **values: str) -> str:
    """Fill prompts/<name>.md; a placeholder without a value is an error, not a silent gap."""
    return _template(name).substitute(values).strip() + "\n"


def instructions() -> str:
    """The server instructions a client's model reads at connection."""
    return (PROMPTS_DIR / "instructions.md").read_text(encoding="utf-8").strip()


def snake(env: str) -> str:
    """'NutAssemblySquare' -> 'nut_assembly_square': how reference policies and templates are named."""
    return re.sub(r"(?<!^)(?=[A-Z])", "_", env).lower()


def py_files(kind: str) -> dict[str, Path]:
    """Reference policies ('policies') or templates ('templates') shipped in resources/, by file stem."""
    folder = resources_dir() / kind
    if not folder.is_dir():
        return {}
    return {p.stem: p for p in sorted(folder.glob("*.py")) if p.is_file() and not p.name.startswith(("_", "."))}


# The constraints in sections (resources/constraints/<section>.md), in the order the whole file reads.
CONSTRAINT_SECTIONS = ("general", "robot", "lift", "stack", "pick_place", "nut", "door", "wipe", "tool_hang", "two_arm")
# Which section an env's family reads, by the env name's prefix; the first match wins.
_FAMILY_SECTIONS = (("TwoArm", "two_arm"), ("PickPlace", "pick_place"), ("NutAssembly", "nut"), ("Lift", "lift"),
                    ("Stack", "stack"), ("Door", "door"), ("Wipe", "wipe"), ("ToolHang", "tool_hang"))
ALL_SECTIONS = "all"


def constraints_dir() -> Path:
    return resources_dir() / "constraints"


def family_section(env: str) -> str | None:
    """The constraints section of an env's family ('pick_place' for PickPlaceCan), None when it has none."""
    return next((section for prefix, section in _FAMILY_SECTIONS if env.startswith(prefix)), None)


def constraint_section(section: str, robot: str = DEFAULT_ROBOT) -> str | None:
    """One section of the constraints worded for `robot` (ALL_SECTIONS: the whole), None when not installed.

    An unknown section is UnknownConstraintSection naming the sections there are.
    """
    if section == ALL_SECTIONS:
        parts = [constraint_section(name, robot) for name in CONSTRAINT_SECTIONS]
        present = [p.strip() for p in parts if p is not None]
        return "\n\n".join(present) + "\n" if present else None
    if section not in CONSTRAINT_SECTIONS:
        raise UnknownConstraintSection(
            f"no constraints section {section!r}; sections: {', '.join((*CONSTRAINT_SECTIONS, ALL_SECTIONS))}.")
    path = constraints_dir() / f"{section}.md"
    return robot_text.fill(path.read_text(encoding="utf-8"), robot) if path.is_file() else None


def constraints_text(robot: str = DEFAULT_ROBOT) -> str | None:
    """The whole constraints, worded for `robot`."""
    return constraint_section(ALL_SECTIONS, robot)


def card_text(card: EnvCard) -> str:
    """The parts of an env card a policy writer needs, as compact markdown (keywords and aliases only serve detect_env)."""
    lines = [f"{card.name}: {card.description}" + (" (two arms)" if card.two_arm else ""), f"Success: {card.success}",
             "Objects:"]
    lines += [f"- {o.name}{f' ({o.colour})' if o.colour else ''}: {o.description}" for o in card.objects]
    lines.append("Observation keys:")
    for k in card.obs_keys:
        shape = "scalar, read with float(obs[key])" if k.scalar else f"shape {k.shape}"
        lines.append(f"- {k.key} ({shape}, {k.unit}): {k.meaning}")
    if card.geometry:
        lines.append("Fixed scene geometry (not in the observations):")
        lines += [f"- {g.name} = {g.value} {g.unit}: {g.description}" for g in card.geometry]
    if card.scene_facts:
        lines.append("Scene facts a policy may request by listing them in EXTRA_OBS: " + ", ".join(card.scene_facts))
    if card.pitfalls:
        lines.append("Pitfalls:")
        lines += [f"- {p}" for p in card.pitfalls]
    lines.append(f"Default horizon: {card.default_horizon} steps at 20 Hz.")
    return "\n".join(lines)


def env_section(card: EnvCard | None, robot: str) -> str:
    """The env card (worded for `robot`) and the robot card in brief; without an env, how to find one."""
    if card is None:
        return ("No env has been chosen yet: call detect_env with the task description, then inspect_env on the best match."
                f"\n\n{robot_section(robot, None)}")
    return f"Env card (roboscribe://envs/{card.name}/{robot}):\n{card_text(card)}\n\n{robot_section(robot, card.name)}"


def robot_section(robot: str, env: str | None) -> str:
    """The robot card in brief, so a policy for any robot is written from that robot's own figures."""
    card = robot_cards.load_robot_card(robot)
    return f"Robot card (roboscribe://robots/{card.robot}, measured in the simulator):\n{robot_cards.summary(card, env)}"


def constraints_section(env: str | None, robot: str) -> str:
    """The general and robot constraints, the env family's section, and where to read the others."""
    inline = ["general", "robot"] + ([family_section(env)] if env and family_section(env) else [])
    texts = [constraint_section(name, robot) for name in inline]
    if any(t is None for t in texts):
        return ("The domain constraints (roboscribe://constraints) are not available on this server yet; "
                "take the action format, frames and gripper sign from inspect_env.")
    others = [name for name in CONSTRAINT_SECTIONS if name not in inline]
    pointer = ("Other sections (other env families): " + ", ".join(f"roboscribe://constraints/{n}/{robot}" for n in others)
               + f"; all of them: roboscribe://constraints/{ALL_SECTIONS}/{robot}.")
    body = "\n\n".join(t.strip() for t in texts if t is not None)
    return f"Domain constraints for the {robot} (roboscribe://constraints/<section>/{robot}):\n{body}\n\n{pointer}"


def _declared_envs(path: Path) -> set[str]:
    """The envs a shipped policy or template says it is for: its ENV constant and its APPLIES_TO tuple."""
    try:
        consts = policy_constants(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError):
        return set()
    envs: set[str] = set()
    for key in ("ENV", "APPLIES_TO"):
        value = consts.get(key)
        if isinstance(value, str):
            envs.add(value)
        elif isinstance(value, (list, tuple)):
            envs.update(str(v) for v in value)
    return envs


def templates_for(env: str) -> list[Path]:
    """Templates whose ENV or APPLIES_TO names `env`."""
    return [path for path in py_files("templates").values() if env in _declared_envs(path)]


def template_for(name: str, robot: str) -> str:
    """The text of template `name` as a policy for `robot` starts from: its robot-constants block rendered from
    `robot`'s card (a file without one, or a robot without a card, as shipped)."""
    text = py_files("templates")[name].read_text(encoding="utf-8")
    if robot_cards.ROBOT_BLOCK_START not in text or robot not in SUPPORTED_ROBOTS:
        return text
    return robot_cards.with_robot_constants(text, robot_cards.load_robot_card(robot))


def reference_section(env: str, robot: str) -> str:
    """Point to the env's reference policy, and inline the template with the critical math for it."""
    parts = []
    reference = py_files("policies").get(snake(env))
    if reference is not None:
        parts.append(f"A reference policy for {env} exists: roboscribe://reference/{reference.stem} (its header states its measured "
                     "success). Read it when the task is this env's standard task; adapt it when the task differs.")
    templates = templates_for(env)
    for template in templates[:1]:
        code = template_for(template.stem, robot).rstrip()
        parts.append(f"Start from this template (roboscribe://templates/{template.stem}): the geometry is already right; "
                     f"tune only the lines marked TUNE unless the task needs more.\n```python\n{code}\n```")
    others = [f"roboscribe://templates/{t.stem}" for t in templates[1:]]
    if others:
        parts.append("Other templates for this env: " + ", ".join(others))
    if not parts:
        return "There is no reference policy or template for this env; the reference policies of other envs show the expected file shape."
    return "\n\n".join(parts)


def design_phases(task: str, card: EnvCard | None, robot: str = DEFAULT_ROBOT) -> str:
    """`card` should be worded for `robot` (registry.get_card(env, robot))."""
    return render("design_phases", task=task, robot=robot, env_section=env_section(card, robot),
                  constraints_section=constraints_section(card.name if card else None, robot))


def write_policy(task: str, card: EnvCard, robot: str, controller: str, plan: str | None) -> str:
    plan_section = (f"The approved phase plan:\n{plan.strip()}" if plan and plan.strip()
                    else "No phase plan was given: design the phases first (reach, grasp, ... each with an exit condition).")
    return render(
        "write_policy",
        task=task,
        env=card.name,
        robot=robot,
        controller=controller,
        plan_section=plan_section,
        env_section=env_section(card, robot),
        constraints_section=constraints_section(card.name, robot),
        reference_section=reference_section(card.name, robot),
    )


def revise_policy(diagnosis: str, code: str | None, card: EnvCard | None, robot: str = DEFAULT_ROBOT) -> str:
    report_section = f"The evaluation report:\n{diagnosis.strip()}"
    code_section = (f"The policy as tested:\n```python\n{code.rstrip()}\n```" if code
                    else "The policy code is not attached: work from the version you tested.")
    return render(
        "revise_policy",
        report_section=report_section,
        code_section=code_section,
        env_section=env_section(card, robot) if card is not None else "",
        constraints_section=constraints_section(card.name if card else None, robot),
    )
