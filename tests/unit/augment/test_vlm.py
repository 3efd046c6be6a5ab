"""The VLM baseline: frame selection and answer cleaning by hand, the client on loopback."""

from __future__ import annotations

import asyncio
import base64
import dataclasses
import socket
from typing import Any

import pytest
from augment_scene import JPEG, PNG, VLM_SAYS, answer, window
from llm_server import ScriptedLlm, Step

from pgg.augment.vlm import (
    Described,
    VlmClient,
    VlmSettings,
    clean_description,
    data_url,
    describe_messages,
    image_mime,
    load_describe_prompt,
    select_frames,
)
from pgg.errors import InvalidInput, NotFound
from pgg.schemas import Window

# --- frame selection: targets t_start + k s, k = 0 .. ceil(duration) - 1 ----------------

QUARTERS = [i * 0.25 for i in range(13)]  # 0.00 .. 3.00 s


@pytest.mark.parametrize(("name", "win", "max_frames", "expected"), [
    # 3 s window, a frame every 0.25 s: targets 0, 1, 2 s -> frames 0, 4, 8
    ("one per second", window(QUARTERS), 4, [0, 4, 8]),
    # 2.5 s: targets 0, 1, 2 (one per started second)
    ("a started second counts", window(QUARTERS[:11]), 4, [0, 4, 8]),
    # targets 10, 11, 12; 11 s is 0.4 s from both 10.6 and 11.4: the earlier wins
    ("nearest, ties to the earlier", window([10.1, 10.6, 11.4, 12.2, 12.9], t_start_s=10.0,
                                            t_end_s=13.0), 4, [0, 1, 3]),
    # only frames 2 and 9 have a usable image: 0 s -> 2, 1 s -> 2 (once), 2 s -> 9
    ("frames without images are skipped", window(QUARTERS, [
        None, None, JPEG, None, None, None, None, None, None, PNG, None, b"GIF89a", None]),
     4, [2, 9]),
    # 10 s, a frame every 0.5 s, at most 4: targets 0, 3, 6, 9 s (spread, ends kept)
    ("capped, spread over the window", window([i * 0.5 for i in range(21)]), 4, [0, 6, 12, 18]),
    ("capped at one", window(QUARTERS), 1, [0]),
    ("a window of zero length", window([5.0]), 4, [0]),
    ("no usable image", window([0.0, 1.0], [None, b"not an image"]), 4, []),
])
def test_select_frames(name: str, win: Window, max_frames: int, expected: list[int]) -> None:
    assert select_frames(win, max_frames) == expected, name


@pytest.mark.parametrize(("data", "mime"), [
    (JPEG, "image/jpeg"), (PNG, "image/png"), (b"GIF89a....", None), (b"\xff\xd8", None),
])
def test_image_mime_reads_the_magic_bytes(data: bytes, mime: str | None) -> None:
    assert image_mime(data) == mime


def test_a_data_url_carries_the_mime_and_the_base64_bytes() -> None:
    assert data_url(PNG) == "data:image/png;base64," + base64.b64encode(PNG).decode()
    with pytest.raises(InvalidInput, match="JPEG or PNG"):
        data_url(b"GIF89a")


def test_the_request_is_one_text_part_then_the_images() -> None:
    system, user = describe_messages(load_describe_prompt(), [JPEG, PNG])
    assert system["role"] == "system" and "one plain English sentence" in system["content"]
    assert "Do not name any building" in system["content"]
    text, *images = user["content"]
    assert text["type"] == "text" and "2 frame" in text["text"]
    assert [i["image_url"]["url"][:22] for i in images] == ["data:image/jpeg;base64",
                                                            "data:image/png;base64,"]
    with pytest.raises(NotFound, match="describe_v1"):
        load_describe_prompt("describe_v0")


# --- cleaning -----------------------------------------------------------------------

@pytest.mark.parametrize(("content", "expected"), [
    (VLM_SAYS, VLM_SAYS),
    (f"  {VLM_SAYS} The sky is overcast. ", VLM_SAYS),                     # first sentence
    (f"<think>\nA path, a building.\n</think>\n\n{VLM_SAYS}", VLM_SAYS),   # reasoning dropped
    (f"<think>hm</think><answer>{VLM_SAYS}</answer>", VLM_SAYS),
    (answer(VLM_SAYS), VLM_SAYS),                                          # JSON anyway
    (f'"{VLM_SAYS}"', VLM_SAYS),
    (f"Description: {VLM_SAYS}", VLM_SAYS),
    ("The images show a person walking along a path.", "A person walking along a path."),
    ("a cyclist rides along a narrow street", "A cyclist rides along a narrow street."),
    ("", None),
    ("   ", None),
    ("<html><body>502 Bad Gateway</body></html>", None),                   # markup
    ('{"error": "model not loaded"}', None),
    ("## Scene\n- a path", None),
    ("I'm sorry, I cannot describe these images.", None),                 # a refusal
    ("A street.", None),                                                   # too short
    ("A person walks past the Kunsthaus near Städtle.", None),             # a name it cannot know
    ("A person walks at 20 km/h along a paved path.", None),               # a speed it cannot know
    ("A person is 50 metres ahead on a paved path.", None),                # nor a distance
    ("A cyclist rides fifty meters ahead on a narrow street.", None),
    ("A person walks along a path near 2 cars.", "A person walks along a path near 2 cars."),
])
def test_clean_description(content: str, expected: str | None) -> None:
    assert clean_description(content) == expected


def test_a_long_sentence_is_cut_at_a_word_boundary() -> None:
    long = "A person walks along a path " + "past a row of parked cars " * 20 + "and a tree."
    text = clean_description(long, max_chars=80)
    assert text == "A person walks along a path past a row of parked cars past a row of parked."


# --- the client against the scripted server ------------------------------------------

def vlm_settings(base_url: str, **kw: Any) -> VlmSettings:
    base: dict[str, Any] = {"read_timeout_s": 0.3, "retries": 1, "backoff_base_s": 0.01,
                            "backoff_max_s": 0.02, "deadline_s": 5.0}
    return dataclasses.replace(VlmSettings.vllm(base_url=base_url), **(base | kw))


def describe(settings: VlmSettings, win: Window) -> Described:
    async def go() -> Described:
        async with VlmClient(settings) as client:
            return await client.describe(win)
    return asyncio.run(go())


def test_the_answer_is_the_baseline_and_the_request_carries_the_frames(llm: ScriptedLlm) -> None:
    llm.push(f"<think>Frames show a path.</think>\n{VLM_SAYS}")
    win = window(QUARTERS, [PNG if i == 4 else JPEG for i in range(len(QUARTERS))])
    done = describe(vlm_settings(llm.base_url, api_key="k"), win)
    assert done == Described(VLM_SAYS, (0, 4, 8))
    (seen,) = llm.seen
    assert seen.path == "/v1/chat/completions" and seen.headers["authorization"] == "Bearer k"
    assert seen.body["model"] == "nvidia/Cosmos-Reason2-8B"
    assert (seen.body["temperature"], seen.body["seed"]) == (0.0, 0)
    urls = seen.image_urls()
    assert [u.split(",")[0] for u in urls] == ["data:image/jpeg;base64", "data:image/png;base64",
                                               "data:image/jpeg;base64"]
    assert base64.b64decode(urls[1].split(",", 1)[1]) == PNG


def test_max_frames_bounds_the_image_parts(llm: ScriptedLlm) -> None:
    llm.push(VLM_SAYS)
    done = describe(vlm_settings(llm.base_url, max_frames=2),
                    window([i * 0.5 for i in range(21)]))
    assert done.text == VLM_SAYS and done.frames == (0, 18)  # targets 0 and 9 s
    assert len(llm.seen[0].image_urls()) == 2


def _closed_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.parametrize(("name", "script", "kw", "reason"), [
    ("500", [Step(status=500, body="boom")] * 2, {}, "UpstreamUnavailable"),
    ("times out", [Step(content=VLM_SAYS, delay_s=0.5)] * 2, {}, "timed out"),
    ("past the deadline", [Step(content=VLM_SAYS, delay_s=0.5)],
     {"read_timeout_s": 5.0, "deadline_s": 0.1}, "deadline"),
    ("garbage", ["<html>oops</html>"], {}, "unusable"),
    ("not a chat completion", [Step(body='{"choices": [')], {}, "not a chat completion"),
    ("rejects the request", [Step(status=400, body="too many images")], {}, "InvalidInput"),
    ("not text", [Step(body='{"choices": [{"message": {"content": [{"type": "text"}]}}]}')],
     {}, "no text content"),
    ("enormous", [Step(content="A person walks along a path. " * 100_000)], {}, "byte cap"),
])
def test_every_failure_is_no_text(llm: ScriptedLlm, name: str, script: list[Step | str],
                                  kw: dict[str, Any], reason: str) -> None:
    llm.push(*script)
    done = describe(vlm_settings(llm.base_url, **kw), window(QUARTERS))
    assert done.text is None and done.frames == (0, 4, 8), name
    assert done.reason is not None and reason in done.reason, done.reason


def test_a_server_that_is_down_is_no_text() -> None:
    done = describe(vlm_settings(f"http://127.0.0.1:{_closed_port()}"), window(QUARTERS))
    assert done.text is None and done.reason is not None and "unreachable" in done.reason


def test_no_usable_frame_sends_no_request(llm: ScriptedLlm) -> None:
    done = describe(vlm_settings(llm.base_url), window(QUARTERS, [None] * len(QUARTERS)))
    assert done == Described(None, (), "no frame has a JPEG or PNG left image")
    assert llm.seen == []


def test_repeated_deadlines_open_the_circuit(llm: ScriptedLlm) -> None:
    llm.push(*[Step(content=VLM_SAYS, delay_s=0.3)] * 2)
    settings = vlm_settings(llm.base_url, read_timeout_s=5.0, deadline_s=0.05,
                            breaker_failures=2)

    async def go() -> list[Described]:
        async with VlmClient(settings) as client:
            return [await client.describe(window(QUARTERS)) for _ in range(3)]
    done = asyncio.run(go())
    assert [d.text for d in done] == [None] * 3
    assert done[2].reason is not None and done[2].reason.startswith("CircuitOpen")
    assert len(llm.seen) == 2  # the third call was refused without a request


def test_settings_are_checked() -> None:
    with pytest.raises(InvalidInput, match="max_frames"):
        VlmSettings(base_url="http://x", max_frames=0)
    chat = VlmSettings(base_url="http://x:8000", api_key="k", max_tokens=99).chat()
    assert (chat.url, chat.api_key, chat.max_tokens) == ("http://x:8000/v1/chat/completions",
                                                         "k", 99)
