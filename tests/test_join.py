"""The SecOC join's rules at one follower (`hil.node.join.FollowerJoin`): a fresh nonce per
challenge, the epoch only from an answer that verifies for it, at most two answers naming the
node judged per challenge (no online guessing of the 24-bit MAC), nothing signed before the
first tick."""

from __future__ import annotations

import os

import can

from firmware_sim.values import TorqueRequestMode
from hil.node.join import ANSWERS_PER_CHALLENGE, FollowerJoin, PlantJoin
from hil.protocol import Protocol, Sender
from hil.protocol.join import JoinIds, answer
from hil.protocol.messages import TcuEngineTorqueReq
from hil.protocol.roles import Role
from hil.protocol.secoc import AuthConfig, derive_keys

PROTOCOL = Protocol()
KEYS = derive_keys(os.urandom(16))
EPOCH = 0x1234ABCD


def _follower() -> tuple[FollowerJoin, object]:
    session = AuthConfig(KEYS).session()
    return FollowerJoin(PROTOCOL, Role.TCU, session), session


def _plant() -> PlantJoin:
    return PlantJoin(PROTOCOL, AuthConfig(KEYS, EPOCH).session(master=True))


def test_a_challenge_answered_by_the_plant_gives_the_epoch_and_a_fresh_nonce_each_time() -> None:
    join, session = _follower()
    first = join.due(0.0)
    assert first is not None and join.due(0.05) is None  # one per period
    second = join.due(0.2)
    assert second is not None and second.data != first.data  # a fresh nonce
    reply = _plant().on_frame(second)
    assert reply is not None
    join.on_frame(reply)
    assert join.joined and session.epoch == EPOCH and not session.synced


def test_an_answer_to_an_old_nonce_or_a_forged_one_gives_nothing() -> None:
    join, session = _follower()
    old = join.due(0.0)
    old_answer = _plant().on_frame(old)
    join.due(0.2)  # the next challenge: another nonce
    join.on_frame(old_answer)  # a replay of the answer to the first
    assert not join.joined and session.epoch is None


def test_at_most_two_answers_naming_the_node_are_judged_per_challenge() -> None:
    join, session = _follower()
    challenge = join.due(0.0)
    ids = JoinIds.of(PROTOCOL)
    forged_keys = AuthConfig(derive_keys(os.urandom(16))).session().keys
    for _ in range(ANSWERS_PER_CHALLENGE):
        join.on_frame(answer(forged_keys, ids, Role.TCU, 1, EPOCH))
    # the budget is spent: even the real answer is not judged now, only after the next challenge
    join.on_frame(_plant().on_frame(challenge))
    assert not join.joined
    join.on_frame(_plant().on_frame(join.due(0.2)))
    assert join.joined and session.epoch == EPOCH


def test_a_joined_follower_signs_nothing_before_its_first_tick() -> None:
    join, session = _follower()
    join.on_frame(_plant().on_frame(join.due(0.0)))
    sender = Sender(PROTOCOL, session)
    request = TcuEngineTorqueReq(TorqueRequestMode.OVERRIDE, 50.0)
    assert sender.frames(request) == ()  # its step is not known: a counter would be wrong
    session.synced, session.step = True, 300
    (frame,) = sender.frames(request)
    assert isinstance(frame, can.Message)
