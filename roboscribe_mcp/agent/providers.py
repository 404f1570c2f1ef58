"""Model providers: one `complete` call over the official openai and anthropic SDKs, with native tool calling.

The loop speaks a provider-neutral message list (JSON-ready dicts, which is also what the transcript stores):
  {"role": "user", "content": [{"type": "text", "text": ...}, {"type": "image", "mime": ..., "data": base64}]}
  {"role": "assistant", "text": ..., "tool_calls": [{"id", "name", "arguments": dict | None, "error": str | None}]}
  {"role": "tool", "results": [{"id", "name", "content": [blocks], "is_error": bool}]}
Each provider turns it into its wire format. Retries with backoff on 429, 5xx, timeouts and dropped connections
are the SDKs' own (they honour retry-after); what is left after the last retry becomes one of our errors.
"""

from __future__ import annotations

import json
import os
import socket
from dataclasses import dataclass
from typing import Any, Protocol
from urllib.parse import urlsplit

import anthropic
import openai

from roboscribe_mcp.errors import MissingApiKey, NextStep, ProviderFailed, ProviderUnreachable, UnknownModel


@dataclass(frozen=True)
class ProviderKind:
    """How to reach one provider: the SDK it speaks, where its key lives, its endpoint and whether it takes images."""

    sdk: str
    key_var: str | None
    base_url: str | None
    images: bool
    key_optional: bool = False


PROVIDERS: dict[str, ProviderKind] = {
    "openai": ProviderKind("openai", "OPENAI_API_KEY", None, images=True),
    "anthropic": ProviderKind("anthropic", "ANTHROPIC_API_KEY", None, images=True),
    "qwen": ProviderKind("openai", "DASHSCOPE_API_KEY", "https://dashscope-intl.aliyuncs.com/compatible-mode/v1", images=False),
    "deepseek": ProviderKind("openai", "DEEPSEEK_API_KEY", "https://api.deepseek.com", images=False),
    # Local servers (Ollama, vLLM, LM Studio) take any key; a hosted one reads it from this variable.
    "openai-compatible": ProviderKind("openai", "OPENAI_COMPATIBLE_API_KEY", None, images=False, key_optional=True),
}

# USD per million input and output tokens, matched by the longest model-name prefix. List prices change: a model
# not here counts tokens but not money, and --budget in money refuses to start for it.
PRICES: dict[str, tuple[float, float]] = {
    "gpt-4o-mini": (0.15, 0.60),
    "gpt-4o": (2.50, 10.00),
    "gpt-4.1": (2.00, 8.00),
    "gpt-4.1-mini": (0.40, 1.60),
    "claude-opus-4": (15.00, 75.00),
    "claude-sonnet-4": (3.00, 15.00),
    "claude-3-5-haiku": (0.80, 4.00),
    "deepseek-chat": (0.27, 1.10),
    "qwen-max": (1.60, 6.40),
}


@dataclass(frozen=True)
class ModelSpec:
    """A parsed --model: provider, model name, the endpoint and the key's variable."""

    provider: str
    name: str
    kind: ProviderKind
    base_url: str | None

    @property
    def price(self) -> tuple[float, float] | None:
        prefixes = [p for p in PRICES if self.name.startswith(p)]
        return PRICES[max(prefixes, key=len)] if prefixes else None

    @property
    def images(self) -> bool:
        # Qwen's vision models take images over the compatible endpoint; its text models do not.
        return self.kind.images or (self.provider == "qwen" and "vl" in self.name)

    def api_key(self) -> str:
        """The key from its environment variable; never from an argument or a file."""
        value = os.environ.get(self.kind.key_var or "", "").strip()
        if value:
            return value
        if self.kind.key_optional:
            return "not-needed"
        raise MissingApiKey(f"{self.provider} needs an API key in the environment variable {self.kind.key_var}, which is unset",
                            NextStep(f"export {self.kind.key_var}=...", "and run again"))


def parse_model(text: str, base_url: str | None = None) -> ModelSpec:
    """'anthropic:claude-sonnet-4-5' -> ModelSpec; an unknown provider or a missing --base-url is refused here."""
    provider, sep, name = text.partition(":")
    known = ", ".join(PROVIDERS)
    if not sep or not provider or not name.strip():
        raise UnknownModel(f"--model {text!r} is not provider:name (e.g. anthropic:claude-sonnet-4-5); providers: {known}")
    kind = PROVIDERS.get(provider.lower())
    if kind is None:
        raise UnknownModel(f"unknown provider {provider!r} in --model {text!r}; providers: {known}")
    url = base_url or kind.base_url
    if provider.lower() == "openai-compatible" and not url:
        raise UnknownModel("openai-compatible needs the endpoint: give --base-url, e.g. http://localhost:11434/v1")
    if url and urlsplit(url).scheme not in ("http", "https"):
        raise UnknownModel(f"--base-url {url!r} is not an http(s) URL")
    return ModelSpec(provider.lower(), name.strip(), kind, url)


def check_reachable(spec: ModelSpec, timeout_s: float = 5.0) -> None:
    """Connect once to the endpoint, so an unreachable server is reported before any work starts."""
    url = spec.base_url or ("https://api.anthropic.com" if spec.kind.sdk == "anthropic" else "https://api.openai.com")
    parts = urlsplit(url)
    port = parts.port or (443 if parts.scheme == "https" else 80)
    try:
        socket.create_connection((parts.hostname or "", port), timeout=timeout_s).close()
    except OSError as exc:
        raise ProviderUnreachable(f"cannot connect to {url} ({exc.strerror or exc})",
                                  NextStep("check --base-url and that the server is running")) from exc


@dataclass
class Reply:
    """One model reply in the neutral form, with what it cost."""

    message: dict[str, Any]
    input_tokens: int
    output_tokens: int
    cost_usd: float | None


class Provider(Protocol):
    spec: ModelSpec

    async def complete(self, system: str, messages: list[dict], tools: list[dict]) -> Reply: ...


def _cost(spec: ModelSpec, tokens_in: int, tokens_out: int) -> float | None:
    price = spec.price
    return None if price is None else (tokens_in * price[0] + tokens_out * price[1]) / 1e6


def _failure(spec: ModelSpec, exc: Exception, max_retries: int) -> Exception:
    """The SDK's final error as ours: what happened, after how many tries."""
    where = spec.base_url or spec.provider
    # The SDKs number each attempt in a request header: the last attempt's count is the retries actually taken.
    request = getattr(exc, "request", None)
    try:
        retries = int(request.headers.get("x-stainless-retry-count", max_retries)) if request is not None else max_retries
    except ValueError:
        retries = max_retries
    if isinstance(exc, (openai.APITimeoutError, anthropic.APITimeoutError)):
        return ProviderUnreachable(f"{where} did not answer within the request timeout ({_tries(retries)})")
    if isinstance(exc, (openai.APIConnectionError, anthropic.APIConnectionError)):
        return ProviderUnreachable(f"lost the connection to {where} ({_tries(retries)})")
    status = getattr(exc, "status_code", None)
    if status in (401, 403):
        return ProviderFailed(f"{where} refused the key in {spec.kind.key_var} (HTTP {status})",
                              NextStep(f"check {spec.kind.key_var}"))
    detail = str(getattr(exc, "message", exc))[:300]
    return ProviderFailed(f"{where} answered HTTP {status} for model {spec.name!r} {_tries(retries)}: {detail}")


def _tries(retries: int) -> str:
    return "on the only try (not retryable)" if retries == 0 else f"on every one of {retries + 1} tries"


def _parse_arguments(raw: str | None) -> tuple[dict | None, str | None]:
    try:
        value = json.loads(raw or "{}")
    except json.JSONDecodeError as exc:
        return None, f"the arguments are not valid JSON ({exc.msg} at character {exc.pos}): {raw[:200]!r}"
    if not isinstance(value, dict):
        return None, f"the arguments must be a JSON object, not {type(value).__name__}"
    return value, None


class OpenAIProvider:
    """Chat Completions with function tools: OpenAI itself and every OpenAI-compatible endpoint."""

    def __init__(self, spec: ModelSpec, timeout_s: float, max_retries: int, max_output_tokens: int) -> None:
        self.spec, self.max_retries, self.max_output_tokens = spec, max_retries, max_output_tokens
        self.client = openai.AsyncOpenAI(api_key=spec.api_key(), base_url=spec.base_url, timeout=timeout_s,
                                         max_retries=max_retries)

    def _wire(self, system: str, messages: list[dict]) -> list[dict]:
        out: list[dict] = [{"role": "system", "content": system}]
        for m in messages:
            if m["role"] == "user":
                out.append({"role": "user", "content": [self._block(b) for b in m["content"] if self._takes(b)]})
            elif m["role"] == "assistant":
                msg: dict[str, Any] = {"role": "assistant", "content": m.get("text") or ("" if not m.get("tool_calls") else None)}
                if m.get("tool_calls"):
                    msg["tool_calls"] = [{"id": c["id"], "type": "function", "function": {
                        "name": c["name"], "arguments": c.get("raw") or json.dumps(c.get("arguments") or {})}}
                        for c in m["tool_calls"]]
                out.append(msg)
            else:
                images = []
                for r in m["results"]:
                    text = "\n".join(b["text"] for b in r["content"] if b["type"] == "text")
                    out.append({"role": "tool", "tool_call_id": r["id"], "content": text or "(no text)"})
                    images += [b for b in r["content"] if b["type"] == "image" and self.spec.images]
                # Tool messages carry text only: images follow as a user message.
                if images:
                    out.append({"role": "user", "content": [{"type": "text", "text": "Images from the tool results above:"},
                                                            *map(self._block, images)]})
        return out

    def _takes(self, block: dict) -> bool:
        return block["type"] == "text" or self.spec.images

    @staticmethod
    def _block(b: dict) -> dict:
        if b["type"] == "text":
            return {"type": "text", "text": b["text"]}
        return {"type": "image_url", "image_url": {"url": f"data:{b['mime']};base64,{b['data']}"}}

    async def complete(self, system: str, messages: list[dict], tools: list[dict]) -> Reply:
        try:
            resp = await self.client.chat.completions.create(
                model=self.spec.name, messages=self._wire(system, messages), max_tokens=self.max_output_tokens,
                tools=[{"type": "function", "function": {"name": t["name"], "description": t["description"],
                                                         "parameters": t["input_schema"]}} for t in tools])
        except openai.APIError as exc:
            raise _failure(self.spec, exc, self.max_retries) from exc
        msg = resp.choices[0].message
        calls = []
        for call in msg.tool_calls or []:
            arguments, error = _parse_arguments(call.function.arguments)
            calls.append({"id": call.id, "name": call.function.name, "arguments": arguments, "error": error,
                          "raw": call.function.arguments})
        usage = resp.usage
        tokens_in, tokens_out = (usage.prompt_tokens, usage.completion_tokens) if usage else (0, 0)
        return Reply({"role": "assistant", "text": msg.content or "", "tool_calls": calls}, tokens_in, tokens_out,
                     _cost(self.spec, tokens_in, tokens_out))


class AnthropicProvider:
    """The Messages API with tool use; tool results carry their images inline."""

    def __init__(self, spec: ModelSpec, timeout_s: float, max_retries: int, max_output_tokens: int) -> None:
        self.spec, self.max_retries, self.max_output_tokens = spec, max_retries, max_output_tokens
        self.client = anthropic.AsyncAnthropic(api_key=spec.api_key(), base_url=spec.base_url, timeout=timeout_s,
                                               max_retries=max_retries)

    @staticmethod
    def _block(b: dict) -> dict:
        if b["type"] == "text":
            return {"type": "text", "text": b["text"]}
        return {"type": "image", "source": {"type": "base64", "media_type": b["mime"], "data": b["data"]}}

    def _wire(self, messages: list[dict]) -> list[dict]:
        out: list[dict] = []
        for m in messages:
            if m["role"] == "assistant":
                content: list[dict] = [{"type": "text", "text": m["text"]}] if m.get("text") else []
                content += [{"type": "tool_use", "id": c["id"], "name": c["name"], "input": c.get("arguments") or {}}
                            for c in m.get("tool_calls", [])]
                out.append({"role": "assistant", "content": content or [{"type": "text", "text": "(no reply)"}]})
                continue
            if m["role"] == "user":
                content = [self._block(b) for b in m["content"]]
            else:
                content = [{"type": "tool_result", "tool_use_id": r["id"], "is_error": r["is_error"],
                            "content": [self._block(b) for b in r["content"]] or [{"type": "text", "text": "(no text)"}]}
                           for r in m["results"]]
            # Tool results travel as a user turn: a note that follows them joins that turn, so turns alternate.
            if out and out[-1]["role"] == "user":
                out[-1]["content"] += content
            else:
                out.append({"role": "user", "content": content})
        return out

    async def complete(self, system: str, messages: list[dict], tools: list[dict]) -> Reply:
        try:
            resp = await self.client.messages.create(
                model=self.spec.name, system=system, messages=self._wire(messages), max_tokens=self.max_output_tokens,
                tools=[{"name": t["name"], "description": t["description"], "input_schema": t["input_schema"]}
                       for t in tools])
        except anthropic.APIError as exc:
            raise _failure(self.spec, exc, self.max_retries) from exc
        text = "".join(b.text for b in resp.content if b.type == "text")
        calls = [{"id": b.id, "name": b.name, "arguments": b.input if isinstance(b.input, dict) else None,
                  "error": None if isinstance(b.input, dict) else "the tool input is not a JSON object"}
                 for b in resp.content if b.type == "tool_use"]
        usage = resp.usage
        tokens_in = usage.input_tokens + (usage.cache_read_input_tokens or 0) + (usage.cache_creation_input_tokens or 0)
        return Reply({"role": "assistant", "text": text, "tool_calls": calls}, tokens_in, usage.output_tokens,
                     _cost(self.spec, tokens_in, usage.output_tokens))


def make_provider(spec: ModelSpec, timeout_s: float, max_retries: int, max_output_tokens: int) -> Provider:
    cls = AnthropicProvider if spec.kind.sdk == "anthropic" else OpenAIProvider
    return cls(spec, timeout_s, max_retries, max_output_tokens)
