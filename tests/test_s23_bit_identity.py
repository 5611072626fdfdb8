"""The step's outputs bit for bit: FormationVectorEnv and the ParallelEnv on ``random`` and ``paper_passage``
at 4, 8 and 16 UAVs, hashed over 300 steps with autoresets, against the hashes main (c8effcc) gave.

The speed work on the step kernel (formation_env/simulator.py) must not change a single bit of the
observations, rewards, infos, terminations or truncations.  ``python tests/test_s23_bit_identity.py`` prints
the hashes of the checkout on ``PYTHONPATH`` (how :data:`EXPECTED` was made, on an export of c8effcc):
comparing two checkouts' output compares them directly, on any machine.  The stored hashes assume this
machine's libm (glibc's cos/sin); a platform with other transcendental roundings would differ at once.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

pytestmark = pytest.mark.filterwarnings("ignore:scenario .* more than max_cycles")  # short episodes on purpose
STEPS = 300
#: sha256 of every step's outputs, per (kind, scenario, UAVs), from main c8effcc.
EXPECTED: dict[str, str] = {
    "vector/random/4": "a8c59df9d6f81b6aa4c9c6359cb89c3d9a543ad3b15688c019dbce7c1e0abbff",
    "vector/random/8": "0eea2b7f1109e43026cbf797ebec404c7700c248c9d64c5343d26e2992f09d38",
    "vector/random/16": "97fdf127ef5b5887812d07e645954c1b1f6d7a1448b6138c98a2ba52e6eba204",
    "vector/paper_passage/4": "3ce5fa572cec06e565681dea3892c0f83f01c970b31dbeabc230dfb5c5f1a646",
    "vector/paper_passage/8": "153a08afe48447a056fa60b34be277dc3fb7edea4e597456b33e79c88e101fc3",
    "vector/paper_passage/16": "d96acb055f69223ea72c5aa301cdc89b243ddf923c1dd4a4428674851a6ad820",
    "parallel/random/4": "8fca647eade5a1325f58741a64eb51b09d9db034c5dd5f0d735673e2a51bbda7",
    "parallel/random/8": "eb25676adb57a31ca82e80eaccb1af11bb20fa87c3d9979861495651c6333703",
    "parallel/random/16": "60d174bfa2b976195c54235ee8228bd948a7f1febf6788d5477262e4f735f20c",
    "parallel/paper_passage/4": "8fe976bded22a87d9ab8f754098ec19c89e12214b36a43e45def2832c84a94b0",
    "parallel/paper_passage/8": "be06d5cb8876fc6af218033474c1f01e42434581e36cf89f9876f5f956ad77d9",
    "parallel/paper_passage/16": "8ffec4dcb6f1e35c8ff895cf9dae88c6c215854c1dc7416cf0f8896a3f2dd71c",
}


def _update(h: hashlib._Hash, *arrays: np.ndarray) -> None:
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(a.tobytes())


def vector_hash(scenario: str, n: int, steps: int = STEPS, B: int = 6) -> tuple[str, int]:
    """Hash of ``steps`` steps of ``FormationVectorEnv(B)`` (autoresets) and the number of episode ends."""
    from formation_env.vector import FormationVectorEnv

    env = FormationVectorEnv(B, scenario=scenario, num_uavs=n, max_cycles=60)
    h = hashlib.sha256()
    obs, infos = env.reset(seed=3)
    _update(h, obs, *(infos[k] for k in sorted(infos)))
    rng = np.random.default_rng(7)
    ends = 0
    for _ in range(steps):
        a = rng.uniform(-1.5, 1.5, (B, n, 2)).astype(np.float32)  # some out of bounds: clipped
        obs, rew, te, tr, infos = env.step(a)
        _update(h, obs, rew, te, tr, *(infos[k] for k in sorted(infos)))
        ends += int((te | tr).sum())
    env.close()
    return h.hexdigest(), ends


def parallel_hash(scenario: str, n: int, steps: int = STEPS) -> tuple[str, int]:
    """Hash of ``steps`` steps of the ParallelEnv (reset with the next seed after each episode end)."""
    import formation_env

    env = formation_env.parallel_env(scenario, num_uavs=n, max_cycles=60)
    h = hashlib.sha256()
    seed = 11
    obs, infos = env.reset(seed=seed)
    agents = list(env.possible_agents)
    rng = np.random.default_rng(5)
    ends = 0
    for _ in range(steps):
        acts = {a: rng.uniform(-1.5, 1.5, 2).astype(np.float32) for a in env.agents}
        obs, rew, te, tr, infos = env.step(acts)
        for a in agents:
            if a in obs:
                _update(h, obs[a], np.array([rew[a], te[a], tr[a]], float))
                _update(h, np.array([float(infos[a][k]) for k in sorted(infos[a])]))
        if not env.agents:
            ends += 1
            seed += 1
            obs, infos = env.reset(seed=seed)
            _update(h, *(obs[a] for a in agents))
    env.close()
    return h.hexdigest(), ends


CASES = [(kind, scen, n) for kind in ("vector", "parallel") for scen in ("random", "paper_passage") for n in (4, 8, 16)]


def case_key(kind: str, scen: str, n: int) -> str:
    return f"{kind}/{scen}/{n}"


def case_hash(kind: str, scen: str, n: int) -> tuple[str, int]:
    return (vector_hash if kind == "vector" else parallel_hash)(scen, n)


@pytest.mark.parametrize(("kind", "scen", "n"), CASES, ids=[case_key(*c) for c in CASES])
def test_step_outputs_match_main(kind: str, scen: str, n: int) -> None:
    digest, ends = case_hash(kind, scen, n)
    assert ends > 0, "the trace must cross an autoreset"
    assert digest == EXPECTED[case_key(kind, scen, n)]


if __name__ == "__main__":
    print(json.dumps({case_key(*c): case_hash(*c)[0] for c in CASES}, indent=1))
