"""The models `apor eval` knows, in the tables' row order: floor baselines first, then the
paper's LLM baselines as PARSEC runs them (TidyBot-Random, APRICOT-NI, CSLM), our JSON CSLM,
PEM, APOLLO as the paper ran it, and our APOLLO-live.

Adding a model: one file here with a class following `base.EvalModel` (subclass `base.Model`
for the defaults), and one line in REGISTRY below.
"""

from __future__ import annotations

from apor.errors import AporError
from apor.eval.models.apollo import ApolloModel
from apor.eval.models.apollo_live import ApolloLiveModel
from apor.eval.models.apricot_ni import APRICOTNIModel
from apor.eval.models.base import EvalContext, EvalModel, Model, ModelRun, Registry, RuntimeRow
from apor.eval.models.contextsortlm import ContextSortLMModel
from apor.eval.models.cslm import CSLMModel
from apor.eval.models.majority import MajorityModel
from apor.eval.models.pem import PEMModel
from apor.eval.models.random import RandomModel
from apor.eval.models.tidybot_random import TidyBotRandomModel

REGISTRY: Registry = {
    m.name: m  # type: ignore[misc]
    for m in (
        RandomModel,
        MajorityModel,
        TidyBotRandomModel,
        APRICOTNIModel,
        ContextSortLMModel,
        CSLMModel,
        PEMModel,
        ApolloModel,
        ApolloLiveModel,
    )
}


class UnknownModelError(AporError):
    """A model name the registry does not have."""


def check_models(names: list[str], where: str) -> list[str]:
    """`names` in table order; UnknownModelError naming `where` (the flag or the file) otherwise."""
    unknown = [n for n in names if n not in REGISTRY]
    if unknown or not names:
        raise UnknownModelError(f"{where}: unknown model(s) {', '.join(unknown) or '(none given)'}; "
                                f"known: {', '.join(REGISTRY)} (apor eval --list-models)")
    return [n for n in REGISTRY if n in names]


def describe() -> str:
    """The registry as `apor eval --list-models` prints it."""
    width, label_width = max(map(len, REGISTRY)), max(len(m.label) for m in REGISTRY.values())
    return "\n".join(
        f"{name:<{width}}  {m.label:<{label_width}}  {'LLM' if m.needs_llm else '   '}  {'seeded' if m.seeded else 'fixed '}  {m.description}"
        for name, m in REGISTRY.items()
    )


__all__ = ["REGISTRY", "EvalContext", "EvalModel", "Model", "ModelRun", "Registry", "RuntimeRow",
           "UnknownModelError", "check_models", "describe"]
