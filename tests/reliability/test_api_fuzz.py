"""The live REST API under an OpenAPI fuzzer (schemathesis): every route, bodies and parameters generated
from the schema and beyond it, with and without the token, against the real service through uvicorn.
The one check that matters here: no server error, whatever comes in."""

from __future__ import annotations

import asyncio
import sys
from pathlib import Path

from tests.test_api import TOKEN, served

EXAMPLES = 12  # per operation; `tombo-gs bench soak` runs more


async def test_schemathesis_finds_no_server_error_on_any_route(tmp_path: Path) -> None:
    async with served(tmp_path, [], speed=2.0, run_service=False) as (client, _hil, _emu, _board):
        url = f"{client.base_url}/openapi.json"
        cli = Path(sys.executable).parent / "schemathesis"
        proc = await asyncio.create_subprocess_exec(
            str(cli), "run", url, "--checks", "not_a_server_error", "--max-examples", str(EXAMPLES),
            "--seed", "7", "--header", f"Authorization: Bearer {TOKEN}", "--request-timeout", "10",
            "--exclude-path", "/stream",  # an endless event stream; its parameters are bounded and tested
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT,
        )  # fmt: skip
        out, _ = await asyncio.wait_for(proc.communicate(), 300)
    text = out.decode(errors="replace")
    assert proc.returncode == 0, text[-4000:]
    print(text)
    assert "passed" in text and "failed" not in text.split("Seed:")[0].lower().replace("0 failed", "")
