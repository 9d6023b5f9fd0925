"""The SecOC-style authenticator (can_db.secoc): the MAC, freshness that outlives restarts, pairing."""

import os

import pytest
from cryptography.hazmat.primitives.ciphers import algorithms
from cryptography.hazmat.primitives.cmac import CMAC

from can_db.secoc import (Authenticator, FreshnessStore, KeyError_, SecurityConfig, SecurityError, Signer, Verifier,
                          load_key, mac, make_authenticator, new_state, read_state, security_from_table)

KEY = bytes.fromhex("2b7e151628aed2a6abf7158809cf4f3c")   # RFC 4493's example key


def test_the_mac_is_aes_cmac_as_rfc_4493_gives_it():
    c = CMAC(algorithms.AES(KEY))
    c.update(bytes.fromhex("6bc1bee22e409f96e93d7e117393172a"))
    assert c.finalize().hex() == "070a16b46b4d4144f79bdd9dd04a287c"   # RFC 4493, example 2
    # ours: ID (2 bytes BE) + payload + freshness (8 bytes BE), truncated to the first 32 bits
    c = CMAC(algorithms.AES(KEY))
    c.update(bytes.fromhex("0100") + bytes(range(8)) + (5).to_bytes(8, "big"))
    assert mac(KEY, 0x100, bytes(range(8)), 5) == int.from_bytes(c.finalize()[:4], "big")


def test_a_verified_frame_is_accepted_once_and_a_replay_of_it_is_stale():
    s, v = Signer(KEY, 1000), Verifier(KEY)
    payload = bytes(range(8))
    fv, tag = s.sign(0x100, payload)
    v.hold(0x100, payload)
    assert v.verify(0x100, fv, tag) == payload
    v.hold(0x100, payload)                        # the same frame and authenticator again
    assert v.verify(0x100, fv, tag) is None and v.rejected_stale == 1
    fv2, tag2 = s.sign(0x100, payload)
    v.hold(0x100, payload)
    assert v.verify(0x100, fv2, tag2) == payload and fv2 == fv + 1


def test_a_wrong_mac_a_wrong_payload_and_a_wrong_id_are_rejected():
    s, v = Signer(KEY, 1), Verifier(KEY)
    fv, tag = s.sign(0x100, b"\x01" * 8)
    v.hold(0x100, b"\x02" * 8)
    assert v.verify(0x100, fv, tag) is None
    v.hold(0x300, b"\x01" * 8)
    assert v.verify(0x300, fv, tag) is None       # a WHEEL_CMD's authenticator does not authenticate a GOAL
    v.hold(0x100, b"\x01" * 8)
    assert v.verify(0x100, fv, tag ^ 1) is None and v.rejected_mac == 3


def test_a_forged_frame_between_a_frame_and_its_authenticator_costs_nothing():
    s, v = Signer(KEY, 1), Verifier(KEY)
    genuine = b"\x11" * 8
    fv, tag = s.sign(0x100, genuine)
    v.hold(0x100, genuine)
    v.hold(0x100, b"\x66" * 8)                    # slipped in by an attacker
    assert v.verify(0x100, fv, tag) == genuine


def test_freshness_beyond_32_bits_is_reconstructed_from_the_last_accepted():
    s, v = Signer(KEY, (1 << 32) - 2), Verifier(KEY)
    for _ in range(5):
        fv, tag = s.sign(0x100, b"\x00" * 8)
        v.hold(0x100, b"\x00" * 8)
        assert v.verify(0x100, fv, tag) is not None
    assert v.last_fv[0x100] == (1 << 32) + 2


def test_freshness_is_reserved_in_blocks_and_grows_across_restarts(tmp_path):
    from can_db.secoc import FV_BLOCK
    f = tmp_path / "c.fv"
    new_state(f, KEY)
    a = FreshnessStore(f, read_state(f, KEY)).reserve()
    b = FreshnessStore(f, read_state(f, KEY)).reserve()   # a restart: never reuses a value of the first run
    assert a == 1 and b == 1 + FV_BLOCK and read_state(f, KEY).tx_next == 1 + 2 * FV_BLOCK
    store = FreshnessStore(f, read_state(f, KEY))
    s = Signer(KEY, store.reserve(), store)
    assert s.sign(0x100, b"")[0] == 1 + 2 * FV_BLOCK


def test_keys_and_the_security_table_are_validated(tmp_path):
    k = tmp_path / "k"
    k.write_text("2b7e151628aed2a6abf7158809cf4f3c\n")
    k.chmod(0o600)
    assert load_key(k) == KEY
    (tmp_path / "short").write_text("abcd")
    (tmp_path / "short").chmod(0o600)
    with pytest.raises(KeyError_, match="128-bit"):
        load_key(tmp_path / "short")
    with pytest.raises(KeyError_, match="cannot read"):
        load_key(tmp_path / "missing")
    with pytest.raises(SecurityError, match="security.authenticate"):
        security_from_table({"authenticate": ["CTRL_STATUS"]})
    with pytest.raises(SecurityError, match="security.colour"):
        security_from_table({"colour": "red"})
    cfg = security_from_table({"key_file": "k"}, relative_to=tmp_path)
    assert cfg.key_file == str(k.resolve())
    assert make_authenticator(SecurityConfig(), "controller") is None   # no key: no authenticator
    new_state(tmp_path / "k.controller.fv", KEY)
    auth = make_authenticator(cfg, "controller")
    assert isinstance(auth, Authenticator) and read_state(tmp_path / "k.controller.fv", KEY).tx_next > 1


def _key(tmp_path, name, data, mode=0o600):
    p = tmp_path / name
    p.write_bytes(data)
    p.chmod(mode)
    return p


def test_both_key_forms_are_read(tmp_path):
    assert load_key(_key(tmp_path, "hex", b"  2b7e151628aed2a6abf7158809cf4f3c\n")) == KEY
    assert load_key(_key(tmp_path, "raw", KEY)) == KEY


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o666, 0o604, 0o620])
def test_a_key_others_may_read_or_change_is_refused(tmp_path, mode):
    with pytest.raises(KeyError_, match=f"mode {mode:04o}.*chmod 600"):
        load_key(_key(tmp_path, "k", KEY.hex().encode(), mode))


def test_a_key_owned_by_another_user_is_refused(tmp_path):
    p = _key(tmp_path, "k", KEY.hex().encode())
    other = os.geteuid() + 1
    try:
        os.chown(p, other, -1)
    except PermissionError:
        pytest.skip("cannot give a file to another user here (not root)")
    with pytest.raises(KeyError_, match=f"owned by user {other}"):
        load_key(p)


@pytest.mark.parametrize("key", [bytes(16), b"\xff" * 16, b"\xab\xcd" * 8, b"\xde\xad\xbe\xef" * 4])
def test_an_all_zero_or_repeated_key_is_refused(tmp_path, key):
    with pytest.raises(KeyError_, match="repeats"):
        load_key(_key(tmp_path, "k", key.hex().encode()))


@pytest.mark.parametrize("data", [b"", b"2b7e", KEY.hex().encode() * 2, b"x" * 17])
def test_a_key_of_the_wrong_size_is_refused(tmp_path, data):
    with pytest.raises(KeyError_, match="128-bit"):
        load_key(_key(tmp_path, "k", data))


def test_a_flood_of_authenticators_costs_at_most_the_mac_budget_a_period():
    """Issue 25 #5: rejecting must cost little. Forged authenticators beyond the period's budget are
    not checked (counted), and the next period's genuine frame is accepted again."""
    from can_db.secoc import MAC_BUDGET, PENDING
    s, v = Signer(KEY, 1), Verifier(KEY)
    for _ in range(PENDING):
        v.hold(0x100, b"\x66" * 8)            # forged frames waiting for an authenticator
    v.new_period()
    for i in range(1000):                       # a flood of forged authenticators in one period
        v.verify(0x100, i, 0xDEADBEEF)
    assert v.budget == 0 and v.over_budget >= 1000 - MAC_BUDGET // PENDING - 1
    genuine = b"\x11" * 8
    fv, tag = s.sign(0x100, genuine)
    v.hold(0x100, genuine)
    assert v.verify(0x100, fv, tag) is None     # this period's budget is gone: not checked
    v.new_period()
    v.hold(0x100, genuine)
    assert v.verify(0x100, fv, tag) == genuine  # the next period: checked, accepted


@pytest.mark.parametrize("data,words", [
    (b"password12345678", "printable characters"),                 # printf password12345678 > k
    (b"0123456789abcdef", "printable characters"),                 # 16 hex digits meant as a 64-bit key
    (bytes(range(16)).hex().encode(), "monotone run"),             # 00 01 02 ... 0f
    (bytes(range(255, 239, -1)).hex().encode(), "monotone run"),   # ff fe fd ...
    ((b"\x11\x22\x33" * 6)[:16].hex().encode(), "repeats 112233"),  # a 3-byte block repeated
    ((bytes(range(8)) + bytes.fromhex("9c4e21d7f03a86b5")).hex().encode(), "monotone run of 8"),
])
def test_a_guessable_key_is_refused_with_how_to_make_one(tmp_path, data, words):
    """Issue 30 #2: low-entropy keys are refused (a repeated block shorter than the key, a monotone
    run, printable ASCII read as raw bytes), and the error says how to make a key."""
    with pytest.raises(KeyError_, match=words) as e:
        load_key(_key(tmp_path, "k", data))
    assert "python -m can_db keygen" in str(e.value)


def test_random_keys_are_not_refused():
    import secrets
    from can_db.secoc import weak_key
    rng = __import__("random").Random(7)
    assert all(weak_key(bytes(rng.randrange(256) for _ in range(16))) is None for _ in range(20000))
    assert all(weak_key(secrets.token_bytes(16)) is None for _ in range(100))   # as keygen makes them
