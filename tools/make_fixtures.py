#!/usr/bin/env python3
"""Generate the MiniGrid/BabyAI reference fixtures under ``tests/fixtures/``.

Purpose
-------
The Rust port (package ``lcsd``) re-implements MiniGrid + the BabyAI levels + the BabyAI expert bot.
This script produced the reference data its tests compare against, from the real Python MiniGrid
(Farama ``minigrid`` 3.2.0, ``gymnasium`` 1.4.0, ``numpy`` 2.4.6).  It is committed only as
documentation of how the fixtures were made: the Rust project never runs Python, and the fixtures are
checked in.

Record formats: ``../shared/babyai-snapshot.md`` (snapshot records, detailed and compact; the
choices it leaves open are listed in ``tests/fixtures/README.md``).  Protocol for every snapshot record::

    env = gymnasium.make(LEVEL)
    obs, _ = env.reset(seed=SEED)
    bot = BabyAIBot(env)
    last = None
    loop: a = bot.replan(last); obs, r, term, trunc, _ = env.step(a); last = a   (until term or trunc)

Sub-commands
------------
``snapshots``  detailed or compact snapshot records for one level and a seed list / range;
               ``--features-out`` also writes one feature line per seed (unlock, blocker, close, ...),
               used to pick the seeds of the detailed records.
``pick``       choose detailed seeds from a features file (greedy feature cover, short episodes first).
``resets``     per-seed reset summaries (``<Short>.jsonl.gz``) and the first 5 seeds in full
               (``<Short>.first5.jsonl.gz``).
``bad``        the malformed records in ``tests/fixtures/snapshots/bad/``.
``meta``       ``tests/fixtures/snapshots/meta.json`` (constants tables, versions, file counts).
``report``     per-file summary; for detailed files the features of every record, computed from the
               record alone (bot_stack, grid_diff).

Exact commands used (run from the repository root, ``PY=VENV/bin/python`` (a venv outside the repository), at most two in
parallel, each in the background with ``nohup ... > /tmp/fixtures_logs/NAME.log 2>&1 &``)::

    # 1. compact records, seeds 0..999
    for L in GoToLocal PutNextLocal Pickup GoToSeq SynthSeq BossLevel; do
      $PY tools/make_fixtures.py snapshots --level BabyAI-$L-v0 --kind compact --seeds 0:1000 \
          --subset seeds-0-999 --out tests/fixtures/snapshots/$L.compact.jsonl.gz --progress 250
    done
    # 1b. the same for the 6 levels added later (MiniGrid's bot fails on some Unlock / MiniBossLevel
    #     seeds: outcomes bot_hang, truncated, bot_exception:AssertionError; see the README)
    for L in GoToObj GoTo PickupLoc Open Unlock MiniBossLevel; do
      $PY tools/make_fixtures.py snapshots --level BabyAI-$L-v0 --kind compact --seeds 0:1000 \
          --subset seeds-0-999 --out tests/fixtures/snapshots/$L.compact.jsonl.gz --progress 250
    done
    # 2. feature scans (not kept) used to choose the detailed seeds; BossLevel also 1000:5000
    $PY tools/make_fixtures.py snapshots --level BabyAI-$L-v0 --kind none --seeds 0:1000 \
        --features-out /tmp/fixtures_scan/$L.features.jsonl
    $PY tools/make_fixtures.py pick --features /tmp/fixtures_scan/$L.features.jsonl [...] --count 12
    # 3. detailed records (the seed lists are in tests/fixtures/README.md)
    $PY tools/make_fixtures.py snapshots --level BabyAI-$L-v0 --kind detailed --seeds S1,S2,... \
        --subset-auto --out tests/fixtures/snapshots/$L.detailed.jsonl.gz
    # 4. reset summaries
    for L in GoToObj GoToLocal GoTo Pickup PickupLoc PutNextLocal Open Unlock GoToSeq SynthSeq \
             BossLevel MiniBossLevel; do
      $PY tools/make_fixtures.py resets --level BabyAI-$L-v0 --seeds 0:1000 --out-dir tests/fixtures/resets
    done
    # 5. malformed records, meta.json, summary
    $PY tools/make_fixtures.py bad --source tests/fixtures/snapshots/GoToLocal.detailed.jsonl.gz \
        --seed 237 --out-dir tests/fixtures/snapshots/bad
    $PY tools/make_fixtures.py meta --out tests/fixtures/snapshots/meta.json
    $PY tools/make_fixtures.py report tests/fixtures/snapshots/*.jsonl.gz

The exact command lines and the chosen seeds are also listed in ``tests/fixtures/README.md``.

Bot failures: an exception from ``replan`` gives outcome ``bot_exception:<Type>`` (message ``str(e)``);
a ``replan`` call that does not return within ``--replan-timeout`` seconds (default 5, SIGALRM via
``setitimer``) gives outcome ``bot_hang``, an extension of the shared format.  In both cases the record
holds the actions executed before the failing call, ``final`` after the last executed step (the start
state with t=0 if none) and the image hash over the reset image and every executed step's image.

Counting ``rejected_during_generation``: ``RoomGridLevel._gen_grid`` loops ``RoomGrid._gen_grid();
gen_mission(); validate_instrs()`` until no ``RejectSampling``/``RecursionError``; every failed try
prints one "Sampling rejected: ..." / "Timeout during mission generation: ..." line.  We wrap the
instance's ``gen_mission`` (calls - 1) and capture stdout (printed lines) and assert both counts agree.
"""

from __future__ import annotations

import argparse
import contextlib
import gzip
import hashlib
import io
import json
import os
import re
import signal
import sys
import time

import gymnasium
import minigrid  # noqa: F401  (registers the BabyAI envs)
import numpy as np
from minigrid.core.constants import (
    COLOR_NAMES,
    COLOR_TO_IDX,
    DIR_TO_VEC,
    OBJECT_TO_IDX,
    STATE_TO_IDX,
)
from minigrid.core.world_object import WorldObj
from minigrid.envs.babyai.core.verifier import (
    AfterInstr,
    AndInstr,
    BeforeInstr,
    GoToInstr,
    ObjDesc,
    OpenInstr,
    PickupInstr,
    PutNextInstr,
    SeqInstr,
)
from minigrid.utils.baby_ai_bot import BabyAIBot

ACTION_NAMES = ["left", "right", "forward", "pickup", "drop", "toggle", "done"]
TOGGLE, PICKUP, DROP, DONE = 5, 3, 4, 6

# Per-replan wall-clock limit (seconds).  MiniGrid's bot can loop forever inside ``replan`` (BabyAI
# Unlock when the locked door is the only door of its colour and no key of that colour is reachable
# without crossing it: Explore -> GoNextTo(door) -> GoNextTo(key) -> Explore ...); such episodes
# get outcome ``bot_hang`` (an extension of the shared format, see tests/fixtures/README.md).
# Normal replans take milliseconds, so the limit never triggers on a terminating replan.
DEFAULT_REPLAN_TIMEOUT = 5.0


class ReplanTimeout(BaseException):
    """Raised from SIGALRM inside ``bot.replan``; a BaseException so the bot's ``except`` can't eat it."""


_IN_REPLAN = [False]


def _on_alarm(signum, frame):
    if _IN_REPLAN[0]:
        raise ReplanTimeout()


def call_replan(bot, last, timeout: float):
    """``bot.replan(last)`` under a wall-clock limit (``timeout`` <= 0: no limit)."""
    if timeout <= 0:
        return bot.replan(last)
    old = signal.signal(signal.SIGALRM, _on_alarm)
    _IN_REPLAN[0] = True
    signal.setitimer(signal.ITIMER_REAL, timeout)
    try:
        return bot.replan(last)
    finally:
        _IN_REPLAN[0] = False
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def dumps(obj) -> str:
    return json.dumps(obj, separators=(",", ":"), ensure_ascii=False)


def open_gz_write(path: str):
    """Text-mode gzip writer with a fixed header (mtime 0, no file name): reruns are byte-identical."""
    raw = open(path, "wb")
    gz = gzip.GzipFile(filename="", mode="wb", fileobj=raw, compresslevel=9, mtime=0)
    return _GzText(gz, raw)


class _GzText(io.TextIOWrapper):
    def __init__(self, gz, raw):
        super().__init__(gz, encoding="utf-8", newline="\n")
        self._raw = raw

    def close(self):
        super().close()
        self._raw.close()


def short_name(level: str) -> str:
    m = re.fullmatch(r"BabyAI-(.+)-v0", level)
    return m.group(1) if m else level


def parse_seeds(spec: str) -> list[int]:
    """``A:B`` (B exclusive) or a comma list ``1,5,9`` (ranges may be mixed: ``0:3,10``)."""
    seeds: list[int] = []
    for part in spec.split(","):
        part = part.strip()
        if not part:
            continue
        if ":" in part:
            a, b = part.split(":")
            seeds.extend(range(int(a), int(b)))
        else:
            seeds.append(int(part))
    return seeds


# --------------------------------------------------------------------------------------------------
# reset with rejection counting


def make_and_reset(level: str, seed: int):
    """``gymnasium.make(level)`` + ``reset(seed=seed)``; returns (env, obs, rejected)."""
    env = gymnasium.make(level)
    base = env.unwrapped
    calls = [0]
    orig = base.gen_mission

    def counting_gen_mission():
        calls[0] += 1
        return orig()

    base.gen_mission = counting_gen_mission
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        obs, _ = env.reset(seed=seed)
    base.gen_mission = orig
    printed = [
        ln
        for ln in buf.getvalue().splitlines()
        if ln.startswith("Sampling rejected") or ln.startswith("Timeout during mission generation")
    ]
    rejected = calls[0] - 1
    assert rejected == len(printed), (level, seed, rejected, printed)
    other = [ln for ln in buf.getvalue().splitlines() if ln not in printed]
    if other:
        sys.stderr.write(f"[{level} {seed}] unexpected stdout: {other}\n")
    return env, obs, rejected


# --------------------------------------------------------------------------------------------------
# serialisation helpers


def xy(p) -> list[int]:
    return [int(p[0]), int(p[1])]


def desc_surface(desc: ObjDesc) -> str:
    """Re-implementation of ``ObjDesc.surface`` without its side effect (it re-runs the matcher)."""
    s = str(desc.type) if desc.type else "object"
    if desc.color:
        s = desc.color + " " + s
    if desc.loc:
        if desc.loc == "front":
            s = s + " in front of you"
        elif desc.loc == "behind":
            s = s + " behind you"
        else:
            s = s + " on your " + desc.loc
    return ("a " if len(desc.obj_set) > 1 else "the ") + s


def desc_json(desc: ObjDesc) -> dict:
    return {
        "type": desc.type,
        "color": desc.color,
        "loc": desc.loc,
        "surface": desc_surface(desc),
        "matches": [xy(p) for p in desc.obj_poss],
        "match_objs": [[o.type, o.color] for o in desc.obj_set],
    }


def instr_json(instr) -> dict:
    if isinstance(instr, PutNextInstr):
        return {"kind": "putnext", "move": desc_json(instr.desc_move), "fixed": desc_json(instr.desc_fixed)}
    if isinstance(instr, GoToInstr):
        return {"kind": "goto", "desc": desc_json(instr.desc)}
    if isinstance(instr, OpenInstr):
        return {"kind": "open", "desc": desc_json(instr.desc)}
    if isinstance(instr, PickupInstr):
        return {"kind": "pickup", "desc": desc_json(instr.desc)}
    for cls, kind in ((BeforeInstr, "before"), (AfterInstr, "after"), (AndInstr, "and")):
        if isinstance(instr, cls):
            return {"kind": kind, "a": instr_json(instr.instr_a), "b": instr_json(instr.instr_b)}
    raise TypeError(f"unknown instruction {instr!r}")


def instr_surface(instr, obj_word=None) -> str:
    """Mission surface rebuilt from the tree; with ``obj_word`` every description becomes it."""

    def d(desc):
        return obj_word if obj_word is not None else desc_surface(desc)

    if isinstance(instr, PutNextInstr):
        return "put " + d(instr.desc_move) + " next to " + d(instr.desc_fixed)
    if isinstance(instr, GoToInstr):
        return "go to " + d(instr.desc)
    if isinstance(instr, OpenInstr):
        return "open " + d(instr.desc)
    if isinstance(instr, PickupInstr):
        return "pick up " + d(instr.desc)
    if isinstance(instr, BeforeInstr):
        return instr_surface(instr.instr_a, obj_word) + ", then " + instr_surface(instr.instr_b, obj_word)
    if isinstance(instr, AfterInstr):
        return instr_surface(instr.instr_a, obj_word) + " after you " + instr_surface(instr.instr_b, obj_word)
    if isinstance(instr, AndInstr):
        return instr_surface(instr.instr_a, obj_word) + " and " + instr_surface(instr.instr_b, obj_word)
    raise TypeError(f"unknown instruction {instr!r}")


def leaves(instr) -> list:
    if isinstance(instr, SeqInstr):
        return leaves(instr.instr_a) + leaves(instr.instr_b)
    return [instr]


def seq_nodes(instr) -> list:
    """Sequence nodes in pre-order (root, then subtree a, then subtree b)."""
    if isinstance(instr, SeqInstr):
        return [instr] + seq_nodes(instr.instr_a) + seq_nodes(instr.instr_b)
    return []


def leaf_descs(instr) -> list[ObjDesc]:
    out = []
    for leaf in leaves(instr):
        for attr in ("desc", "desc_move", "desc_fixed"):
            if hasattr(leaf, attr):
                out.append(getattr(leaf, attr))
    return out


def carrying_json(obj):
    if obj is None:
        return None
    return {"type": obj.type, "color": obj.color, "enc": [int(v) for v in obj.encode()]}


def cell_state(cell):
    if cell.type != "door":
        return None
    if cell.is_open:
        return "open"
    return "locked" if cell.is_locked else "closed"


def cells_json(grid) -> list[dict]:
    out = []
    for y in range(grid.height):
        for x in range(grid.width):
            c = grid.get(x, y)
            if c is None:
                continue
            out.append(
                {
                    "x": x,
                    "y": y,
                    "type": c.type,
                    "color": c.color,
                    "state": cell_state(c),
                    "enc": [int(v) for v in c.encode()],
                }
            )
    return out


def subgoal_json(sg) -> list:
    kind = type(sg).__name__
    assert kind.endswith("Subgoal"), kind
    kind = kind[: -len("Subgoal")]
    d = sg.datum
    if d is None:
        dj = None
    elif isinstance(d, ObjDesc):
        dj = {"desc": [d.type, d.color, d.loc]}
    elif isinstance(d, WorldObj):
        dj = {"obj": [d.type, d.color, xy(d.cur_pos)]}
    else:
        dj = {"pos": xy(d)}
    return [kind, dj, sg.reason]


def seq_value(v):
    if v is False:
        return False
    assert v in ("continue", "success", "failure"), v
    return v


def grid_sha256(grid) -> str:
    enc = np.ascontiguousarray(grid.encode(), dtype=np.uint8)
    assert enc.shape == (grid.width, grid.height, 3)
    return hashlib.sha256(enc.tobytes()).hexdigest()


def image_bytes(img) -> bytes:
    a = np.ascontiguousarray(img, dtype=np.uint8)
    assert a.shape == (7, 7, 3)
    return a.tobytes()


# --------------------------------------------------------------------------------------------------
# one episode


def run_episode(level: str, seed: int, kind: str, subset: str = "", replan_timeout: float = DEFAULT_REPLAN_TIMEOUT):
    """Run the protocol; returns (record or None, features dict)."""
    env, obs, rejected = make_and_reset(level, seed)
    u = env.unwrapped
    instr = u.instrs
    mission = obs["mission"]
    assert mission == u.mission == instr_surface(instr), (mission, instr_surface(instr))
    W, H = u.width, u.height
    start_enc = u.grid.encode()

    rec = {
        "level": level,
        "seed": seed,
        "subset": subset,
        "env_class": type(u).__name__,
        "width": W,
        "height": H,
        "room_size": u.room_size,
        "num_rows": u.num_rows,
        "num_cols": u.num_cols,
        "agent_view_size": u.agent_view_size,
        "max_steps": int(u.max_steps),
        "mission": mission,
        "rejected_during_generation": rejected,
        "instr": instr_json(instr),
        "num_subgoal_instrs": len(leaves(instr)),
    }
    init = {
        "agent_pos": xy(u.agent_pos),
        "agent_dir": int(u.agent_dir),
        "carrying": carrying_json(u.carrying),
        "grid_enc": start_enc.tolist(),
    }
    if kind == "detailed":
        init["cells"] = cells_json(u.grid)
        init["obs"] = {"image": obs["image"].tolist(), "direction": int(obs["direction"]), "mission": mission}
    else:
        init["obs"] = {"direction": int(obs["direction"]), "mission": mission}
    rec["init"] = init

    feats = {
        "seed": seed,
        "root": rec["instr"]["kind"],
        "kinds": sorted({lf["kind"] for lf in _leaf_jsons(rec["instr"])}),
        "has_loc": any(d.loc is not None for d in leaf_descs(instr)),
        "rejected": rejected,
        "unlock": False,  # an Open subgoal with reason Unlock or KeepKey on the bot stack
        "toggle_locked": False,  # a toggle action facing a locked door
        "keepkey": False,
        "unlock_carrying": False,  # Open found a locked door while carrying something
        "blocker": False,  # picked up a non-target object to clear a path
        "blocker_carrying": False,
        "close": False,
        "drop": False,
        "explore": False,
        "putnext_door": False,  # PutNext facing an open door -> GoNextTo(fwd + 2*dir)
        "misaligned": False,  # after a drop, some desc's obj_poss no longer pairs with obj_set
        "same_step_seq": False,  # a Before/After node finished both parts on one step
    }

    bot = BabyAIBot(env)
    last = None
    actions: list[int] = []
    steps: list[dict] = []
    rewards_nonzero = []
    img_hash = hashlib.sha256(image_bytes(obs["image"]))
    outcome = None
    exc_msg = None
    prev_enc = start_enc
    seqs = seq_nodes(instr)
    final = {
        "t": 0,
        "reward": 0.0,
        "terminated": False,
        "truncated": False,
        "agent_pos": xy(u.agent_pos),
        "agent_dir": int(u.agent_dir),
        "carrying": None,
    }
    while True:
        prev_seq_done = [(n.a_done, n.b_done) for n in seqs]
        try:
            a = call_replan(bot, last, replan_timeout)
        except ReplanTimeout:
            outcome = "bot_hang"
            exc_msg = (
                f"bot.replan() did not return within {replan_timeout:g} s "
                f"(per-replan time limit; {len(actions)} actions executed before this replan)"
            )
            break
        except Exception as e:  # noqa: BLE001
            outcome = "bot_exception:" + type(e).__name__
            exc_msg = str(e)
            break
        a = int(a)
        stack = bot.stack
        # --- features from the stack after replan
        for i, sg in enumerate(stack):
            k = type(sg).__name__
            if k == "OpenSubgoal" and sg.reason in ("Unlock", "KeepKey"):
                feats["unlock"] = True
                if sg.reason == "KeepKey":
                    feats["keepkey"] = True
            elif k == "CloseSubgoal":
                feats["close"] = True
            elif k == "ExploreSubgoal" or (k == "GoNextToSubgoal" and sg.reason == "Explore"):
                feats["explore"] = True
        fwd_cell = u.grid.get(*u.front_pos)
        if a == TOGGLE and fwd_cell is not None and fwd_cell.type == "door" and fwd_cell.is_locked:
            feats["toggle_locked"] = True
        if a == PICKUP and len(stack) >= 3:
            names = [type(sg).__name__ for sg in stack]
            below = stack[-2]
            if (
                names[-1] == "PickupSubgoal"
                and names[-2] == "GoNextToSubgoal"
                and not isinstance(below.datum, (ObjDesc, WorldObj))
                and below.reason is None
                and names[-3] == "DropSubgoal"
            ):
                feats["blocker"] = True
                if (
                    len(stack) >= 5
                    and names[-5] == "PickupSubgoal"
                    and names[-4] == "GoNextToSubgoal"
                    and not isinstance(stack[-4].datum, (ObjDesc, WorldObj))
                ):
                    feats["blocker_carrying"] = True
        if len(stack) >= 8 and u.carrying is not None:
            names = [type(s).__name__ for s in stack[-8:]]
            if names == [
                "PickupSubgoal",
                "GoNextToSubgoal",
                "OpenSubgoal",
                "GoNextToSubgoal",
                "PickupSubgoal",
                "GoNextToSubgoal",
                "DropSubgoal",
                "GoNextToSubgoal",
            ] and isinstance(stack[-3].datum, ObjDesc) and stack[-3].datum.type == "key":
                feats["unlock_carrying"] = True
        if stack and type(stack[-1]).__name__ == "GoNextToSubgoal" and len(stack) >= 2:
            if (
                getattr(stack[-2], "reason", None) == "PutNext"
                and stack[-1].reason is None
                and not isinstance(stack[-1].datum, (ObjDesc, WorldObj))
            ):
                if fwd_cell is not None and fwd_cell.type == "door":
                    feats["putnext_door"] = True
        stack_json = [subgoal_json(sg) for sg in stack] if kind == "detailed" else None

        obs, reward, terminated, truncated, _ = env.step(a)
        last = a
        actions.append(a)
        t = int(u.step_count)
        reward = float(reward)
        if reward != 0:
            rewards_nonzero.append([t, reward])
        img_hash.update(image_bytes(obs["image"]))
        if a == DROP:
            feats["drop"] = True
            for d in leaf_descs(instr):
                if len(d.obj_poss) != len(d.obj_set) or any(
                    tuple(xy(o.cur_pos)) != tuple(xy(p)) for o, p in zip(d.obj_set, d.obj_poss)
                ):
                    feats["misaligned"] = True
        for n, (pa, pb) in zip(seqs, prev_seq_done):
            if isinstance(n, (BeforeInstr, AfterInstr)):
                if pa != "success" and pb != "success" and n.a_done == "success" and n.b_done == "success":
                    feats["same_step_seq"] = True
        final = {
            "t": t,
            "reward": reward,
            "terminated": bool(terminated),
            "truncated": bool(truncated),
            "agent_pos": xy(u.agent_pos),
            "agent_dir": int(u.agent_dir),
            "carrying": carrying_json(u.carrying),
        }
        if kind == "detailed":
            enc = u.grid.encode()
            changed = np.argwhere(np.any(enc != prev_enc, axis=2))  # x outer, y inner
            grid_diff = [[int(x), int(y), *[int(v) for v in enc[x, y]]] for x, y in changed]
            prev_enc = enc
            step = {
                "t": t,
                "action": a,
                "reward": reward,
                "terminated": bool(terminated),
                "truncated": bool(truncated),
                "agent_pos": final["agent_pos"],
                "agent_dir": final["agent_dir"],
                "carrying": final["carrying"],
                "direction": int(obs["direction"]),
                "image": obs["image"].tolist(),
                "grid_diff": grid_diff,
            }
            if seqs:
                step["seq_status"] = [[seq_value(n.a_done), seq_value(n.b_done)] for n in seqs]
            step["bot_stack"] = stack_json
            steps.append(step)
        if terminated or truncated:
            if terminated and reward > 0:
                outcome = "success"
            elif terminated:
                outcome = "terminated_failure"
            else:
                outcome = "truncated"
            break
        if a == DONE:
            outcome = "bot_done_early"
            break

    rec["actions"] = actions
    rec["num_steps"] = len(actions)
    rec["outcome"] = outcome
    if exc_msg is not None:
        rec["bot_exception_message"] = exc_msg
    if kind == "detailed":
        rec["steps"] = steps
    else:
        rec["final"] = final
        rec["rewards_nonzero"] = rewards_nonzero
        rec["obs_images_sha256"] = img_hash.hexdigest()
    feats["num_steps"] = len(actions)
    feats["outcome"] = outcome
    feats["max_steps"] = rec["max_steps"]
    env.close()
    return rec, feats


def _leaf_jsons(node):
    if node["kind"] in ("before", "after", "and"):
        return _leaf_jsons(node["a"]) + _leaf_jsons(node["b"])
    return [node]


# --------------------------------------------------------------------------------------------------
# sub-commands


def cmd_snapshots(args):
    seeds = parse_seeds(args.seeds)
    out = open_gz_write(args.out) if args.out and args.kind != "none" else None
    fout = open(args.features_out, "w") if args.features_out else None
    subsets = {}
    if args.subsets:
        subsets = json.load(open(args.subsets))
    t0 = time.time()
    outcomes: dict[str, int] = {}
    kind = "compact" if args.kind == "none" else args.kind
    for n, seed in enumerate(seeds):
        subset = subsets.get(str(seed), args.subset)
        rec, feats = run_episode(args.level, seed, kind, subset, args.replan_timeout)
        if args.subset_auto and kind == "detailed":
            rec["subset"] = "detailed:" + "+".join(detailed_features(rec))
        outcomes[rec["outcome"]] = outcomes.get(rec["outcome"], 0) + 1
        if rec["outcome"] != "success":
            print(f"  seed {seed}: {rec['outcome']} after {rec['num_steps']} steps"
                  + (f" ({rec['bot_exception_message']!r})" if "bot_exception_message" in rec else ""),
                  flush=True)
        if out:
            out.write(dumps(rec) + "\n")
        if fout:
            fout.write(dumps(feats) + "\n")
        if (n + 1) % args.progress == 0 or n + 1 == len(seeds):
            dt = time.time() - t0
            print(
                f"{args.level} {args.kind}: {n + 1}/{len(seeds)} seeds, {dt:.1f}s, "
                f"{(n + 1) / dt:.2f}/s, outcomes {outcomes}",
                flush=True,
            )
    if out:
        out.close()
    if fout:
        fout.close()
    print(f"DONE {args.level} {args.kind} {len(seeds)} seeds in {time.time() - t0:.1f}s outcomes {outcomes}", flush=True)


PICK_FEATURES = [
    "unlock",
    "keepkey",
    "toggle_locked",
    "unlock_carrying",
    "blocker",
    "blocker_carrying",
    "close",
    "drop",
    "putnext_door",
    "misaligned",
    "same_step_seq",
    "explore",
    "has_loc",
    "rejected",
    "root:before",
    "root:after",
    "root:and",
    "kind:goto",
    "kind:open",
    "kind:pickup",
    "kind:putnext",
]


def feature_set(f) -> set[str]:
    s = {k for k in PICK_FEATURES if f.get(k) is True}
    if f.get("rejected"):
        s.add("rejected")
    s.add("root:" + f["root"])
    for k in f["kinds"]:
        s.add("kind:" + k)
    if f["outcome"] != "success":
        s.add("outcome:" + f["outcome"])
    return s


def cmd_pick(args):
    feats = []
    for path in args.features:
        with open(path) as fh:
            feats.extend(json.loads(ln) for ln in fh if ln.strip())
    feats = [f for f in feats if f["num_steps"] <= args.max_steps]
    feats.sort(key=lambda f: (f["num_steps"], f["seed"]))
    fs = {f["seed"]: feature_set(f) for f in feats}
    chosen: list[int] = []
    covered: dict[str, int] = {}
    want = args.count
    # greedy: each round take the seed that adds the most not-yet-covered (or covered < target)
    # feature weight, preferring short episodes; rare features weigh more.
    freq: dict[str, int] = {}
    for s in fs.values():
        for k in s:
            freq[k] = freq.get(k, 0) + 1
    while len(chosen) < want:
        best = None
        for f in feats:
            sd = f["seed"]
            if sd in chosen:
                continue
            gain = 0.0
            for k in fs[sd]:
                c = covered.get(k, 0)
                if c < args.per_feature:
                    gain += (1.0 / (1 + c)) * (1.0 + 10.0 / max(freq[k], 1))
            score = gain - f["num_steps"] / args.length_penalty
            if gain > 0 and (best is None or score > best[0]):
                best = (score, sd)
        if best is None:
            # every feature covered: fill with episodes spread over the episode-length
            # distribution (quantiles of num_steps), so that typical episodes are included too
            rest = [f for f in feats if f["seed"] not in chosen]
            if not rest:
                break
            k = want - len(chosen)
            for q in range(k):
                f = rest[min(len(rest) - 1, int((q + 0.5) / k * len(rest)))]
                if f["seed"] not in chosen:
                    chosen.append(f["seed"])
                    for kk in fs[f["seed"]]:
                        covered[kk] = covered.get(kk, 0) + 1
            break
        chosen.append(best[1])
        for k in fs[best[1]]:
            covered[k] = covered.get(k, 0) + 1
    print(",".join(str(s) for s in chosen))
    byseed = {f["seed"]: f for f in feats}
    subsets = {}
    for sd in chosen:
        tags = sorted(fs[sd])
        subsets[str(sd)] = "detailed:" + "+".join(tags)
        print(f"  seed {sd}: {byseed[sd]['num_steps']} steps, {' '.join(tags)}", file=sys.stderr)
    print(f"  coverage: {dict(sorted(covered.items()))}", file=sys.stderr)
    print(f"  available: {dict(sorted(freq.items()))}", file=sys.stderr)
    if args.subsets_out:
        with open(args.subsets_out, "w") as fh:
            json.dump(subsets, fh, indent=1)


def template_of(instr) -> str:
    return instr_surface(instr, obj_word="OBJ")


def reset_summary(level: str, seed: int, full: bool) -> dict:
    env, obs, rejected = make_and_reset(level, seed)
    u = env.unwrapped
    instr = u.instrs
    assert obs["mission"] == u.mission == instr_surface(instr)
    num_doors = num_objects = 0
    locked = False
    for c in u.grid.grid:
        if c is None or c.type == "wall":
            continue
        if c.type == "door":
            num_doors += 1
            locked = locked or bool(c.is_locked)
        else:
            num_objects += 1
    rec = {
        "seed": seed,
        "mission": u.mission,
        "max_steps": int(u.max_steps),
        "agent_pos": xy(u.agent_pos),
        "agent_dir": int(u.agent_dir),
        "grid_sha256": grid_sha256(u.grid),
        "width": u.width,
        "height": u.height,
        "num_subgoal_instrs": len(leaves(instr)),
        "rejected_during_generation": rejected,
        "template": template_of(instr),
        "num_doors": num_doors,
        "num_objects": num_objects,
        "has_locked_door": locked,
    }
    if full:
        rec["grid_enc"] = u.grid.encode().tolist()
        rec["instr"] = instr_json(instr)
    env.close()
    return rec


def cmd_resets(args):
    seeds = parse_seeds(args.seeds)
    short = short_name(args.level)
    os.makedirs(args.out_dir, exist_ok=True)
    t0 = time.time()
    nfull = args.first
    with open_gz_write(os.path.join(args.out_dir, f"{short}.jsonl.gz")) as out, open_gz_write(
        os.path.join(args.out_dir, f"{short}.first{nfull}.jsonl.gz")
    ) as out_full:
        rej = 0
        for n, seed in enumerate(seeds):
            full = n < nfull
            rec = reset_summary(args.level, seed, full)
            rej += rec["rejected_during_generation"]
            if full:
                out_full.write(dumps(rec) + "\n")
                rec = {k: v for k, v in rec.items() if k not in ("grid_enc", "instr")}
            out.write(dumps(rec) + "\n")
    print(
        f"DONE resets {args.level}: {len(seeds)} seeds in {time.time() - t0:.1f}s, "
        f"rejected {rej} ({rej / len(seeds):.3f}/seed)",
        flush=True,
    )


def _read_jsonl_gz(path):
    with gzip.open(path, "rt", encoding="utf-8") as fh:
        return [json.loads(ln) for ln in fh if ln.strip()]


def cmd_bad(args):
    recs = _read_jsonl_gz(args.source)
    base = next(r for r in recs if r["seed"] == args.seed) if args.seed is not None else recs[0]
    os.makedirs(args.out_dir, exist_ok=True)

    def write(name, rec_or_text):
        path = os.path.join(args.out_dir, name)
        text = rec_or_text if isinstance(rec_or_text, str) else dumps(rec_or_text) + "\n"
        with open(path, "w", encoding="utf-8") as fh:
            fh.write(text)
        print(f"wrote {path} ({len(text)} bytes)")

    def clone():
        return json.loads(dumps(base))

    # 1. unknown colour name in an instruction description
    r = clone()
    leaf = _leaf_jsons(r["instr"])[0]
    d = leaf.get("desc") or leaf.get("move")
    d["color"] = "pink"
    r["subset"] = "bad:unknown colour name 'pink' in instr description"
    write("unknown_colour.jsonl", r)
    # 2. unknown colour index (7) in a grid_enc triple (a wall at [0][0])
    r = clone()
    r["init"]["grid_enc"][0][0] = [2, 7, 0]
    for c in r["init"].get("cells", []):
        if c["x"] == 0 and c["y"] == 0:
            c["enc"] = [2, 7, 0]
    r["subset"] = "bad:colour index 7 in init.grid_enc[0][0]"
    write("unknown_colour_index.jsonl", r)
    # 3. agent inside a wall
    r = clone()
    r["init"]["agent_pos"] = [0, 0]
    r["subset"] = "bad:init.agent_pos [0,0] is a wall"
    write("agent_in_wall.jsonl", r)
    # 4. ragged grid: column 3 one cell short
    r = clone()
    r["init"]["grid_enc"][3] = r["init"]["grid_enc"][3][:-1]
    r["subset"] = "bad:init.grid_enc[3] has height-1 cells"
    write("ragged_grid.jsonl", r)
    # 5. missing field: init.grid_enc removed
    r = clone()
    del r["init"]["grid_enc"]
    r["subset"] = "bad:init.grid_enc missing"
    write("missing_field.jsonl", r)
    # 6. invalid JSON: line 1 is valid, line 2 is the same record cut off mid-way
    good = dumps(base)
    write("invalid_json.jsonl", good + "\n" + good[: len(good) // 2] + "\n")
    # 7. truncated gzip stream: a valid .jsonl.gz cut to half its bytes
    raw = gzip.compress((good + "\n").encode("utf-8"), compresslevel=9, mtime=0)
    path = os.path.join(args.out_dir, "truncated.jsonl.gz")
    with open(path, "wb") as fh:
        fh.write(raw[: len(raw) // 2])
    print(f"wrote {path} ({len(raw) // 2} of {len(raw)} bytes)")


def detailed_features(r) -> list[str]:
    """Features of one detailed record, computed from the record alone (bot_stack, grid_diff)."""
    g = [[list(c) for c in col] for col in r["init"]["grid_enc"]]
    tags = set()
    tags.add("root:" + r["instr"]["kind"])
    for lf in _leaf_jsons(r["instr"]):
        tags.add("kind:" + lf["kind"])
        for d in (lf.get("desc"), lf.get("move"), lf.get("fixed")):
            if d and d["loc"]:
                tags.add("loc")
    if r["rejected_during_generation"]:
        tags.add("rejected")
    pos, dirn = r["init"]["agent_pos"], r["init"]["agent_dir"]
    for s in r["steps"]:
        st = s["bot_stack"]
        for kind, datum, reason in st:
            if kind == "Open" and reason in ("Unlock", "KeepKey"):
                tags.add("stack:Open/" + reason)
            if kind == "Close":
                tags.add("stack:Close")
            if kind == "Explore" or reason == "Explore":
                tags.add("explore")
        fx, fy = pos[0] + DIR_TO_VEC[dirn][0], pos[1] + DIR_TO_VEC[dirn][1]
        before = g[fx][fy] if 0 <= fx < len(g) and 0 <= fy < len(g[0]) else None
        for x, y, *e in s["grid_diff"]:
            g[x][y] = e
        after = g[fx][fy] if before is not None else None
        a = s["action"]
        if a == TOGGLE and before and before[0] == 4:
            if before[2] == 2 and after[2] == 0:
                tags.add("toggle:unlock")
            elif before[2] == 1 and after[2] == 0:
                tags.add("toggle:open")
            elif before[2] == 0 and after[2] == 1:
                tags.add("toggle:close")
        if a == PICKUP and s["carrying"] and len(st) >= 3:
            names = [e[0] for e in st]
            if names[-1] == "Pickup" and names[-2] == "GoNextTo" and st[-2][1] and "pos" in st[-2][1] \
                    and st[-2][2] is None and names[-3] == "Drop":
                tags.add("blocker")
                if len(st) >= 5 and names[-5] == "Pickup" and names[-4] == "GoNextTo" and "pos" in (st[-4][1] or {}):
                    tags.add("blocker:carrying")
        if a == DROP and s["grid_diff"]:
            tags.add("drop")
        pos, dirn = s["agent_pos"], s["agent_dir"]
    if r["outcome"] != "success":
        tags.add("outcome:" + r["outcome"])
    return sorted(tags)


def cmd_report(args):
    for path in args.files:
        recs = _read_jsonl_gz(path)
        outc: dict[str, int] = {}
        for r in recs:
            outc[r["outcome"]] = outc.get(r["outcome"], 0) + 1
        ns = [r["num_steps"] for r in recs]
        print(f"{os.path.basename(path)}: {len(recs)} records, seeds {recs[0]['seed']}..{recs[-1]['seed']}, "
              f"steps min/mean/max {min(ns)}/{sum(ns) / len(ns):.1f}/{max(ns)}, outcomes {outc}, "
              f"{os.path.getsize(path)} bytes")
        if "steps" in recs[0]:
            for r in recs:
                print(f"  seed {r['seed']:5d} {r['num_steps']:4d} steps  {' '.join(detailed_features(r))}  | {r['mission']}")


def cmd_meta(args):
    root = os.path.dirname(os.path.abspath(args.out))
    files = {}
    for name in sorted(os.listdir(root)):
        if name.endswith(".jsonl.gz"):
            recs = _read_jsonl_gz(os.path.join(root, name))
            outc: dict[str, int] = {}
            for r in recs:
                outc[r["outcome"]] = outc.get(r["outcome"], 0) + 1
            files[name] = {
                "records": len(recs),
                "bytes": os.path.getsize(os.path.join(root, name)),
                "seeds": [r["seed"] for r in recs] if len(recs) <= 50 else f"{recs[0]['seed']}..{recs[-1]['seed']}",
                "outcomes": outc,
            }
    import gymnasium as g
    import minigrid as m

    meta = {
        "format": "babyai-snapshot (see tests/fixtures/README.md)",
        "generator": "tools/make_fixtures.py",
        "versions": {"minigrid": m.__version__, "gymnasium": g.__version__, "numpy": np.__version__,
                     "python": sys.version.split()[0]},
        "protocol": "env = gymnasium.make(LEVEL); obs, _ = env.reset(seed=SEED); bot = BabyAIBot(env); "
        "last = None; loop a = bot.replan(last); obs, r, term, trunc, _ = env.step(a); last = a "
        "until term or trunc",
        "constants": {
            "OBJECT_TO_IDX": OBJECT_TO_IDX,
            "COLOR_TO_IDX": COLOR_TO_IDX,
            "STATE_TO_IDX": STATE_TO_IDX,
            "COLOR_NAMES": list(COLOR_NAMES),
            "DIR_TO_VEC": [xy(v) for v in DIR_TO_VEC],
            "actions": {n: i for i, n in enumerate(ACTION_NAMES)},
            "agent_view_size": 7,
        },
        "files": files,
    }
    with open(args.out, "w") as fh:
        json.dump(meta, fh, indent=1)
        fh.write("\n")
    print(f"wrote {args.out}")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)

    s = sub.add_parser("snapshots", help="snapshot records (detailed/compact) for one level")
    s.add_argument("--level", required=True)
    s.add_argument("--kind", choices=["detailed", "compact", "none"], required=True,
                   help="'none' = only the features scan")
    s.add_argument("--seeds", required=True, help="A:B (B exclusive) or comma list")
    s.add_argument("--out")
    s.add_argument("--features-out")
    s.add_argument("--subset", default="", help="value of the informational 'subset' field")
    s.add_argument("--subsets", help="JSON {seed: subset} (from 'pick --subsets-out')")
    s.add_argument("--subset-auto", action="store_true",
                   help="detailed: subset = 'detailed:' + features computed from the record")
    s.add_argument("--progress", type=int, default=50)
    s.add_argument("--replan-timeout", type=float, default=DEFAULT_REPLAN_TIMEOUT,
                   help="seconds per bot.replan() call before the episode is recorded as 'bot_hang' "
                   "(0 = no limit)")
    s.set_defaults(func=cmd_snapshots)

    s = sub.add_parser("pick", help="choose detailed seeds from features files")
    s.add_argument("--features", nargs="+", required=True)
    s.add_argument("--count", type=int, default=12)
    s.add_argument("--per-feature", type=int, default=2)
    s.add_argument("--max-steps", type=int, default=400, help="ignore episodes longer than this")
    s.add_argument("--length-penalty", type=float, default=400.0)
    s.add_argument("--subsets-out")
    s.set_defaults(func=cmd_pick)

    s = sub.add_parser("resets", help="per-seed reset summaries for one level")
    s.add_argument("--level", required=True)
    s.add_argument("--seeds", required=True)
    s.add_argument("--out-dir", required=True)
    s.add_argument("--first", type=int, default=5)
    s.set_defaults(func=cmd_resets)

    s = sub.add_parser("bad", help="malformed records for error tests")
    s.add_argument("--source", required=True)
    s.add_argument("--seed", type=int)
    s.add_argument("--out-dir", required=True)
    s.set_defaults(func=cmd_bad)

    s = sub.add_parser("report", help="summaries / features of snapshot files (from the records alone)")
    s.add_argument("files", nargs="+")
    s.set_defaults(func=cmd_report)

    s = sub.add_parser("meta", help="meta.json with constants and file counts")
    s.add_argument("--out", required=True)
    s.set_defaults(func=cmd_meta)

    args = p.parse_args(argv)
    args.func(args)


if __name__ == "__main__":
    main()
