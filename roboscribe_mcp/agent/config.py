"""The settings of one standalone run: the model, the limits and the evaluation defaults, one docstring per field.

Saved as run.json in the run folder, so `--resume` continues with exactly the settings the run started with.
"""

from __future__ import annotations

import re

from pydantic import BaseModel, ConfigDict, Field

from roboscribe_mcp.errors import BadAgentSetting
from roboscribe_mcp.models.common import DEFAULT_CONTROLLER, DEFAULT_ROBOT, ControllerName, RobotName

_BUDGET_RE = re.compile(r"^\s*(?:\$\s*(?P<usd>\d+(?:\.\d+)?)|(?P<usd2>\d+(?:\.\d+)?)\s*(?:usd|\$)|(?P<tok>\d+)\s*(?:tokens?|k)?)\s*$",
                        re.IGNORECASE)


class AgentConfig(BaseModel):
    """How `roboscribe-mcp run` works on one task."""

    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True)

    task: str = Field(min_length=1, max_length=2000)
    """The task in plain language, as the user typed it."""
    model: str
    """`provider:name`, e.g. `anthropic:claude-sonnet-4-5`, `openai:gpt-5`, `openai-compatible:llama3`."""
    base_url: str | None = None
    """Endpoint of an OpenAI-compatible server (required for `openai-compatible`), or an override of the provider's."""
    threshold: float = Field(0.8, ge=0, le=1)
    """Verified success rate (submit_policy, on fresh seeds) at which the run ends as done."""
    max_turns: int = Field(40, ge=1, le=1000)
    """Model replies allowed over both stages; reaching it ends the run with the best policy so far."""
    budget_tokens: int | None = Field(None, ge=1)
    """Input plus output tokens allowed over the run; None for no token limit."""
    budget_usd: float | None = Field(None, gt=0)
    """Money allowed over the run at the model's list prices; None for no money limit."""
    robot: RobotName = DEFAULT_ROBOT
    """Robot the policy is written for."""
    controller: ControllerName = DEFAULT_CONTROLLER
    """Arm controller the policy is written for."""
    test_episodes: int = Field(10, ge=1, le=200)
    """Episodes of each test_policy call; best-so-far compares tests on these same seeds."""
    test_seed_start: int = Field(0, ge=0)
    """First seed of the test episodes."""
    horizon: int | None = Field(None, ge=1, le=10_000)
    """Episode length for tests and verification; None for the env card's."""
    submit_name: str | None = Field(None, pattern=r"^[a-z0-9][a-z0-9_-]{0,63}$")
    """File name (without .py) the policy is submitted under; None derives it from the env."""
    feedback: bool = False
    """Ask the human for feedback after every test."""
    request_timeout_s: float = Field(120.0, gt=0, le=3600)
    """Seconds one model request may take before it is retried."""
    max_retries: int = Field(4, ge=0, le=20)
    """Retries of a model request on a rate limit (429), a server error (5xx), a timeout or a dropped connection."""
    max_output_tokens: int = Field(8192, ge=256, le=128_000)
    """Most tokens the model may write in one reply."""
    report_video: bool = True
    """Render an mp4 of the best iteration's first episode at the end, linked from report.html."""
    tie_margin: float = Field(0.1, ge=0, le=1)
    """Two detect_env candidates whose scores differ by at most this fraction of the best are asked about."""


def parse_budget(text: str | None) -> tuple[int | None, float | None]:
    """'200000' or '200k' tokens, '$2' or '2usd' money -> (tokens, usd); None for no budget."""
    if text is None:
        return None, None
    match = _BUDGET_RE.match(text)
    if match is None:
        raise BadAgentSetting(f"--budget {text!r} is neither a token count (200000, 200k) nor money ($2, 2usd)")
    if match["tok"]:
        tokens = int(match["tok"]) * (1000 if text.strip().lower().endswith("k") else 1)
        return tokens, None
    return None, float(match["usd"] or match["usd2"])
