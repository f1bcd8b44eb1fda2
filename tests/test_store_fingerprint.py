"""A sweep's fingerprint survives a config field added later (store.FINGERPRINT_NEUTRAL_FIELDS):
the runs stored before the field existed stay that sweep's, and a field that is not registered
is caught here instead of silently orphaning every stored sweep."""

from __future__ import annotations

import dataclasses
import hashlib
import json

import pytest

from evaluation import store
from mapopt.config import ScenarioConfig

# The fingerprints of two configs as stored before link.shadowing_field_features existed
# (sweep.json of a `mapopt reproduce` made at commit 95a104d). A new field, or a changed
# default, changes them: register the field in FINGERPRINT_NEUTRAL_FIELDS with the value that
# behaves as before, or (a changed default) update these two digests knowingly.
STORED = {
    ("paper", 0, 300): "32bffe7819a7f9c9deda0edea0ef3eb1c7541341d0dd4324c41dc89000ee9090",
    ("realistic", 7, 50): "b06c175440123a784bf733228b51350e0b455b51b697170955a23222b29ef0d2",
}


@pytest.mark.parametrize(("preset", "seed", "steps"), sorted(STORED))
def test_fingerprint_is_that_of_the_stored_sweeps(preset: str, seed: int, steps: int) -> None:
    got = store.sweep_fingerprint(ScenarioConfig.preset(preset), seed, steps)
    assert got == STORED[preset, seed, steps], (
        "a config field was added or a default changed: every stored sweep would be refused; "
        "add the field to evaluation.store.FINGERPRINT_NEUTRAL_FIELDS with its neutral value"
    )


def test_a_neutral_field_off_its_neutral_value_is_fingerprinted() -> None:
    base = ScenarioConfig()
    other = dataclasses.replace(
        base, link=dataclasses.replace(base.link, shadowing_field_features=128)
    )
    assert store.sweep_fingerprint(other, 0, 300) != store.sweep_fingerprint(base, 0, 300)


def test_the_fingerprint_is_the_hash_of_the_config_without_its_neutral_fields() -> None:
    as_dict = ScenarioConfig().to_dict()
    for dotted, neutral in store.FINGERPRINT_NEUTRAL_FIELDS.items():
        section, name = as_dict, dotted.split(".")
        for part in name[:-1]:
            section = section[part]
        assert section[name[-1]] == neutral  # every neutral value is today's default
        del section[name[-1]]
    text = json.dumps({"config": as_dict, "seed": 3, "steps": 9}, sort_keys=True)
    want = hashlib.sha256(text.encode()).hexdigest()
    assert store.sweep_fingerprint(ScenarioConfig(), 3, 9) == want
