"""Redis state store (redis-py asyncio): one pipelined read, one Lua script per commit.

Keys of a recording all start with :meth:`RecordingKey.prefix`
(``pgg:{robot:recording}:``), so they hash to one Redis Cluster slot and a
script or transaction may touch them together:

==============================  ======  =================================================
key                             type    holds
==============================  ======  =================================================
``<prefix>rec``                 hash    record name -> record bytes (:mod:`records`)
``<prefix>ver``                 hash    record name -> version (absent = 0)
``<prefix>meta``                hash    ``hwm`` -> highest applied ``seq``
``<prefix>w:<window_id>``       string  zlib-compressed result of an applied window
==============================  ======  =================================================

The three hashes expire ``recording_ttl_s`` after the latest commit (every commit
refreshes them); results expire ``result_ttl_s`` after their commit, after which a
replay of that window is answered as late. :data:`COMMIT_LUA` is the whole commit.
"""

from __future__ import annotations

import contextlib
import hashlib
import time
import zlib
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import redis.asyncio as aioredis
from redis import exceptions as rexc
from redis.asyncio.retry import Retry
from redis.backoff import NoBackoff

from pgg.errors import PggError, UpstreamUnavailable
from pgg.state.store import (
    CommitOutcome,
    Committed,
    Duplicate,
    Late,
    RecordingKey,
    Snapshot,
    VersionConflict,
    check_commit_args,
)

#: The atomic commit. Checks in order: already applied (exactly once), late seq,
#: versions of everything read; only then writes, so a failed check writes nothing
#: and a script either runs whole or not at all (Redis runs scripts atomically and
#: replicates / appends their effects as one MULTI/EXEC).
COMMIT_LUA = """
-- KEYS: 1 records hash, 2 versions hash, 3 meta hash, 4 this window's result key
-- ARGV: 1 seq, 2 result, 3 result TTL (ms), 4 recording TTL (ms), 5 n checked names,
--       then n pairs (name, expected version), then pairs (name, bytes) to write
-- seq and hwm stay decimal strings: Lua numbers are doubles, which tell seqs above
-- 2^53 apart no more (2^53 + 1 would be late after 2^53).
local function seq_le(a, b)  -- a <= b for canonical non-negative decimal strings
  if #a ~= #b then return #a < #b end
  for i = 1, #a do
    local x, y = string.byte(a, i), string.byte(b, i)
    if x ~= y then return x < y end
  end
  return true
end
local cached = redis.call('GET', KEYS[4])
if cached then return {1, cached} end
local hwm = redis.call('HGET', KEYS[3], 'hwm')
if hwm and seq_le(ARGV[1], hwm) then return {2, hwm} end
local n = tonumber(ARGV[5])
local bad = {}
for i = 6, 5 + 2 * n, 2 do
  local have = tonumber(redis.call('HGET', KEYS[2], ARGV[i]) or '0')
  if have ~= tonumber(ARGV[i + 1]) then bad[#bad + 1] = ARGV[i] end
end
if #bad > 0 then return {3, bad} end
for i = 6 + 2 * n, #ARGV, 2 do
  redis.call('HSET', KEYS[1], ARGV[i], ARGV[i + 1])
  redis.call('HINCRBY', KEYS[2], ARGV[i], 1)
end
redis.call('HSET', KEYS[3], 'hwm', ARGV[1])
redis.call('SET', KEYS[4], ARGV[2], 'PX', ARGV[3])
for i = 1, 3 do redis.call('PEXPIRE', KEYS[i], ARGV[4]) end
return {0}
"""
COMMIT_SHA = hashlib.sha1(COMMIT_LUA.encode()).hexdigest()

#: What :meth:`RedisStore.ping` runs: a script, as every commit is one (a user whose
#: ACL denies scripting fails readiness instead of every window).
PING_LUA = "return redis.call('PING')"
PING_SHA = hashlib.sha1(PING_LUA.encode()).hexdigest()

#: Server replies that mean "Redis is there but cannot serve now" (-> 503, retry later).
_UNAVAILABLE: tuple[type[Exception], ...] = (
    rexc.ConnectionError, rexc.TimeoutError, rexc.OutOfMemoryError, rexc.ReadOnlyError,
    rexc.MasterDownError, rexc.ClusterDownError, rexc.TryAgainError, rexc.NoPermissionError,
    OSError, TimeoutError)
_GLOB = str.maketrans({c: "\\" + c for c in "*?[]\\"})
_SCAN_COUNT = 1000


@contextlib.contextmanager
def translate_errors(what: str, store: str = "state store") -> Iterator[None]:
    """Redis errors -> pgg errors at the boundary, as ``"<store>: <what> failed: ..."``."""
    try:
        yield
    except _UNAVAILABLE as exc:
        raise UpstreamUnavailable(f"{store}: {what} failed: {exc}") from exc
    except rexc.RedisError as exc:
        raise PggError(f"{store}: {what} failed: {exc}") from exc



def _keys(key: RecordingKey) -> tuple[str, str, str]:
    p = key.prefix()
    return p + "rec", p + "ver", p + "meta"


def _result_key(key: RecordingKey, window_id: str) -> str:
    return f"{key.prefix()}w:{window_id}"


class RedisStore:
    """A :class:`pgg.state.store.StateStore` on Redis >= 7.

    Args:
        url: ``redis://host:port/db`` (``rediss://``, ``unix://`` too).
        result_ttl_s: how long a window's result is kept for duplicate detection (s).
            Results are the largest keys; a few minutes covers client retries.
        recording_ttl_s: a recording's records expire this long after its last commit.
        socket_timeout_s: per-command and connect timeout (s); an unreachable or hung
            Redis fails within about twice this (one reconnecting retry).
    """

    def __init__(self, url: str, *, result_ttl_s: float = 600.0,
                 recording_ttl_s: float = 7 * 86400.0, socket_timeout_s: float = 1.0) -> None:
        self._result_ttl_ms = max(1, round(result_ttl_s * 1000))
        self._recording_ttl_ms = max(1, round(recording_ttl_s * 1000))
        self._redis: aioredis.Redis = aioredis.Redis.from_url(
            url, socket_timeout=socket_timeout_s, socket_connect_timeout=socket_timeout_s,
            retry=Retry(NoBackoff(), 1), decode_responses=False)

    async def read(self, key: RecordingKey, window_id: str, names: Sequence[str]) -> Snapshot:
        """One MULTI/EXEC pipeline: result, hwm, records and versions of ``names``."""
        rec, ver, meta = _keys(key)
        names = list(names)
        with translate_errors("read"):
            async with self._redis.pipeline(transaction=True) as pipe:
                pipe.get(_result_key(key, window_id))
                pipe.hget(meta, "hwm")
                if names:
                    pipe.hmget(rec, names)
                    pipe.hmget(ver, names)
                replies: list[Any] = await pipe.execute()
        cached, hwm = replies[0], replies[1]
        datas: list[bytes | None] = replies[2] if names else []
        vers: list[bytes | None] = replies[3] if names else []
        return Snapshot(
            -1 if hwm is None else int(hwm),
            None if cached is None else zlib.decompress(cached),
            {n: d for n, d in zip(names, datas, strict=True) if d is not None},
            {n: 0 if v is None else int(v) for n, v in zip(names, vers, strict=True)})

    async def commit(self, key: RecordingKey, window_id: str, seq: int,
                     versions: Mapping[str, int], records: Mapping[str, bytes],
                     result: bytes) -> CommitOutcome:
        """One EVALSHA of :data:`COMMIT_LUA` (EVAL when the server lost its script cache)."""
        check_commit_args(seq, versions, records)
        keys = [*_keys(key), _result_key(key, window_id)]
        args: list[bytes | str | int] = [str(seq), zlib.compress(result, 1), self._result_ttl_ms,
                                         self._recording_ttl_ms, len(versions)]
        for name, version in versions.items():
            args += [name, version]
        for name, data in records.items():
            args += [name, data]
        with translate_errors("commit"):
            try:
                reply = await self._redis.evalsha(COMMIT_SHA, len(keys), *keys, *args)
            except rexc.NoScriptError:
                reply = await self._redis.eval(COMMIT_LUA, len(keys), *keys, *args)
        code = int(reply[0])
        if code == 0:
            return Committed()
        if code == 1:
            return Duplicate(zlib.decompress(reply[1]))
        if code == 2:
            return Late(int(reply[1]))
        return VersionConflict(tuple(sorted(n.decode() for n in reply[1])))

    async def tracks(self, key: RecordingKey) -> dict[str, bytes]:
        """HGETALL of the records hash."""
        with translate_errors("tracks"):
            raw: dict[Any, Any] = await self._redis.hgetall(_keys(key)[0])
        return {k.decode(): v for k, v in raw.items()}

    async def _scan(self, key: RecordingKey, suffix: str = "") -> list[bytes]:
        pattern = (key.prefix() + suffix).translate(_GLOB) + "*"
        return [k async for k in self._redis.scan_iter(match=pattern, count=_SCAN_COUNT)]

    async def erase(self, key: RecordingKey) -> int:
        """UNLINK the three hashes at once, then SCAN MATCH the results and UNLINK them.

        In this order nothing of the erased state survives a window committed
        meanwhile: a result written before the hashes went exists throughout the
        SCAN that follows, so the SCAN finds it (a key written during a SCAN may be
        missed), and a window that read the recording before that cannot commit
        after it (its ``"_meta"`` version is gone: a version conflict, then a
        re-read of the empty recording). A window that read after it starts the
        recording anew; its result may go too (a retry of it is then late).

        SCAN walks the whole keyspace (in steps), so this costs O(keys in the database):
        fine for an operator action, not for a hot path.
        """
        with translate_errors("erase"):
            deleted = int(await self._redis.unlink(*_keys(key)))
            found = await self._scan(key, "w:")
            for i in range(0, len(found), _SCAN_COUNT):
                deleted += int(await self._redis.unlink(*found[i:i + _SCAN_COUNT]))
        return deleted

    async def finish(self, key: RecordingKey, ttl_s: float) -> None:
        """PEXPIRE ... LT on every key of the recording (never extends a shorter TTL),
        in one MULTI/EXEC: a commit between two of them would leave the hashes with
        different TTLs (part of the recording outliving the rest)."""
        ttl_ms = max(1, round(ttl_s * 1000))
        with translate_errors("finish"):
            found = await self._scan(key)
            async with self._redis.pipeline(transaction=True) as pipe:
                for k in found:
                    pipe.pexpire(k, ttl_ms, lt=True)
                await pipe.execute()

    async def ping(self) -> float:
        """Round trip (s) of a script that PINGs; checks that Redis keeps what it is given.

        Raises:
            UpstreamUnavailable: Redis is unreachable, refuses scripts (ACL), or may
                evict pgg's keys: a ``maxmemory`` with a ``maxmemory-policy`` other
                than ``noeviction`` (every pgg key has a TTL, so the ``volatile-*``
                policies evict them too) drops records, versions or high-water marks
                of live recordings under memory pressure, silently.
        """
        t0 = time.perf_counter()
        with translate_errors("ping"):
            try:
                await self._redis.evalsha(PING_SHA, 0)
            except rexc.NoScriptError:
                await self._redis.eval(PING_LUA, 0)
        elapsed = time.perf_counter() - t0
        with translate_errors("ping"):
            try:
                memory: dict[str, Any] = await self._redis.info("memory")
                replication: dict[str, Any] = await self._redis.info("replication")
            except rexc.NoPermissionError:  # INFO denied: nothing more can be checked
                return elapsed
        if replication.get("role", "master") != "master":
            # read-only: every commit fails; writable (replica-read-only no): what it
            # takes is lost at its next sync with the master
            raise UpstreamUnavailable(
                "state store: the Redis of PGG_REDIS_URL is a replica of "
                f"{replication.get('master_host')}:{replication.get('master_port')}, which "
                "cannot keep recording state: point PGG_REDIS_URL at the master")
        policy = memory.get("maxmemory_policy", "noeviction")
        if int(memory.get("maxmemory", 0) or 0) > 0 and policy != "noeviction":
            raise UpstreamUnavailable(
                f"state store: maxmemory-policy is {policy} with maxmemory "
                f"{memory.get('maxmemory')} B: Redis would evict recording state under "
                "memory pressure and lose it silently; set maxmemory-policy noeviction "
                "(a full Redis then refuses windows with 503 instead)")
        return elapsed

    async def close(self) -> None:
        """Close the connection pool."""
        await self._redis.aclose()
