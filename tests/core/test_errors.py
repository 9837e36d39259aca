"""The error base (core/errors.py): the message is the string, bad input is exit 2 and a 400."""

from __future__ import annotations

from nerfhub.errors import InputError, NerfhubError


def test_an_input_error_is_bad_input_everywhere() -> None:
    err = InputError("data/x.json: no frames")
    assert isinstance(err, NerfhubError)
    assert str(err) == err.message == "data/x.json: no frames"
    assert (err.exit_code, err.http_status) == (2, 400)
