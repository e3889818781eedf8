"""The Lua scripts that change job state, each one atomic on the Redis server.

Job record (a hash at ``Keys.job``): ``job_id``, ``status``, ``stage``,
``stages`` (comma list, pipeline order), ``pipeline`` (its name: ``rearrange``,
``ingest``; absent in records older than named pipelines), ``created_at``, ``error`` (problem
JSON or absent), ``fingerprint`` and per stage ``<s>.status``,
``<s>.started_at``, ``<s>.finished_at``, ``<s>.attempts`` (also the fencing
token of the current attempt) and ``<s>.last_error``.

Every script that changes the record appends a snapshot of it to the job's
event stream (the SSE log), in the same script.  The scripts that end a job
(COMMIT of the last stage, FAIL, BEGIN past the dead-letter limit) also write
its one "ended" entry (``Keys.ended``), so a client waiting for the end
(``Prefer: wait``) is woken once, not by every event.
"""

from __future__ import annotations

_RATE = r"""
-- an optional key left out: the job's "unused" key (Keys.unused: KEYS[1] .. ':-', under the
-- prefix, so an ACL user limited to it may pass it; never written), or '' (older callers)
local function absent(key)
  return key == '' or key == KEYS[1] .. ':-'
end

-- the caller's fixed-window counter (absent when rate limiting is off): true when over the limit
local function over_rate(key, limit)
  if absent(key) then return false end
  local n = redis.call('INCR', key)
  if n == 1 then redis.call('EXPIRE', key, 120) end
  return n > tonumber(limit)
end
"""

_PRELUDE = (
    _RATE
    + r"""
-- the job record as a table (nil when there is none): read once per script; the script's changes
-- go to the hash and to this table together (put/drop), so the event it appends is the record as
-- the script leaves it without reading it again
local function load(job)
  local flat = redis.call('HGETALL', job)
  if #flat == 0 then return nil end
  local m = {}
  for i = 1, #flat, 2 do m[flat[i]] = flat[i + 1] end
  return m
end

local function put(job, m, ...)
  local a = {...}
  for i = 1, #a, 2 do m[a[i]] = a[i + 1] end
  redis.call('HSET', job, unpack(a))
end

local function drop(job, m, name)
  if m[name] ~= nil then
    m[name] = nil
    redis.call('HDEL', job, name)
  end
end

-- the record as the API's JobStatus (JSON), written out piece by piece (a third cheaper than nested
-- tables through cjson.encode).  Stage names, statuses, times and attempt counts go in as they
-- are: the scripts write them from the stage list, their own words, now_iso()/Redis's clock and
-- integers, none with a character JSON would escape; the error is stored as JSON and goes in as
-- it is (not decoded and encoded again); the ids from outside are encoded
local function snapshot(m)
  local p = {'{"job_id":', cjson.encode(m['job_id']), ',"status":', cjson.encode(m['status']), ',"stages":{'}
  local first = true
  for s in string.gmatch(m['stages'] or '', '[^,]+') do
    if not first then p[#p + 1] = ',' end
    first = false
    p[#p + 1] = '"'
    p[#p + 1] = s
    p[#p + 1] = '":{"status":"'
    p[#p + 1] = m[s .. '.status'] or 'pending'
    local started, finished = m[s .. '.started_at'], m[s .. '.finished_at']
    p[#p + 1] = started and ('","started_at":"' .. started .. '"') or '","started_at":null'
    p[#p + 1] = finished and (',"finished_at":"' .. finished .. '"') or ',"finished_at":null'
    p[#p + 1] = ',"attempts":'
    p[#p + 1] = m[s .. '.attempts'] or '0'
    p[#p + 1] = '}'
  end
  p[#p + 1] = '},"stage":'
  local stage = m['stage']
  p[#p + 1] = (stage and stage ~= '') and cjson.encode(stage) or 'null'
  p[#p + 1] = ',"error":'
  p[#p + 1] = m['error'] or 'null'
  p[#p + 1] = ',"created_at":'
  p[#p + 1] = cjson.encode(m['created_at'])
  p[#p + 1] = '}'
  return table.concat(p)
end

-- append the record ``m`` (as the script leaves it) to the job's event log.  The log's lifetime
-- is the record's: both are given the TTL by CREATE (XADD keeps it); no later script writes to a
-- job whose record has expired (BEGIN finds it gone, COMMIT and FAIL are fenced)
local function emit(m, events, maxlen)
  redis.call('XADD', events, 'MAXLEN', '~', maxlen, '*', 'data', snapshot(m))
end

-- the job's one "ended" entry: what a wait for the end blocks on; and its payload (a capture
-- file, '<job>:payload', as Keys names it) dropped: no stage reads it once the job has ended, so
-- Redis holds an upload only while its job is queued or running
local function mark_ended(ended, status, ttl, job)
  redis.call('XADD', ended, 'MAXLEN', 1, '*', 'status', status)
  redis.call('EXPIRE', ended, ttl)
  redis.call('DEL', job .. ':payload')
end

-- Redis's clock as '2026-12-18T12:34:56.789Z' (what now_iso() writes), for a script that cannot be
-- told the time: days to a civil date after H. Hinnant's days_from_civil inverse
local function iso_utc(secs, ms)
  local z = math.floor(secs / 86400) + 719468
  local rem = secs % 86400
  local era = math.floor(z / 146097)
  local doe = z - era * 146097
  local yoe = math.floor((doe - math.floor(doe / 1460) + math.floor(doe / 36524) - math.floor(doe / 146096)) / 365)
  local doy = doe - (365 * yoe + math.floor(yoe / 4) - math.floor(yoe / 100))
  local mp = math.floor((5 * doy + 2) / 153)
  local d = doy - math.floor((153 * mp + 2) / 5) + 1
  local m = mp + 3
  if mp >= 10 then m = mp - 9 end
  local y = yoe + era * 400
  if m <= 2 then y = y + 1 end
  return string.format('%04d-%02d-%02dT%02d:%02d:%02d.%03dZ', y, m, d, math.floor(rem / 3600),
                       math.floor(rem % 3600 / 60), rem % 60, ms)
end

local function server_now()
  local t = redis.call('TIME')
  return iso_utc(tonumber(t[1]), math.floor(tonumber(t[2]) / 1000))
end

local function next_stage(m, stage)
  local found = false
  for s in string.gmatch(m['stages'] or '', '[^,]+') do
    if found then return s end
    if s == stage then found = true end
  end
  return nil
end
"""
)

# KEYS: job, request, first stream, events, idempotency key, rate key, payload key (each the
#       job's unused key, Keys.unused, when it has none / rate limiting is off)
# ARGV: job_id, created_at, stages csv, request json, fingerprint, ttl, events maxlen, rate limit,
#       pipeline name, payload bytes ('' when none)
# -> {'created'|'existing'|'conflict', job id} | {'limited', ''}
# (The caller's request is counted here: rate limit and job in one round trip.  The payload, a
# capture file, is written only when the job is created: a replayed request writes nothing.)
CREATE = (
    _PRELUDE
    + r"""
if over_rate(KEYS[6], ARGV[8]) then return {'limited', ''} end
local ttl = tonumber(ARGV[6])
if not absent(KEYS[5]) then
  local held = redis.call('GET', KEYS[5])
  if held then
    local sep = string.find(held, ' ', 1, true)
    local id = string.sub(held, 1, sep - 1)
    if string.sub(held, sep + 1) ~= ARGV[5] then return {'conflict', id} end
    return {'existing', id}
  end
  redis.call('SET', KEYS[5], ARGV[1] .. ' ' .. ARGV[5], 'EX', ttl)
end
local first = string.match(ARGV[3], '[^,]+')
local m = {}
put(KEYS[1], m, 'job_id', ARGV[1], 'status', 'queued', 'stage', first, 'stages', ARGV[3],
    'created_at', ARGV[2], 'fingerprint', ARGV[5], 'pipeline', ARGV[9])
redis.call('EXPIRE', KEYS[1], ttl)
redis.call('SET', KEYS[2], ARGV[4], 'EX', ttl)
if not absent(KEYS[7]) then redis.call('SET', KEYS[7], ARGV[10], 'EX', ttl) end
redis.call('XADD', KEYS[3], '*', 'job_id', ARGV[1])
emit(m, KEYS[4], ARGV[7])
redis.call('EXPIRE', KEYS[4], ttl)
return {'created', ARGV[1]}
"""
)

# BEGIN's work on one delivered entry, shared by BEGIN and BEGIN_DELIVERED.  k: the keys (job, stream,
# events, dead, request, ended); a: stage, group, entry, max deliveries, now, dead-letter problem json,
# ttl, events maxlen, dead-letter maxlen, consumer, output key prefix of the job
_BEGIN_FN = r"""
local function begin(k, a)
  local stage, group, entry = a.stage, a.group, a.entry
  local m = load(k.job)
  if m == nil then
    redis.call('XACK', k.stream, group, entry)
    return {'gone', 0}
  end
  if m['status'] == 'failed' or m['status'] == 'succeeded' then
    redis.call('XACK', k.stream, group, entry)
    return {'finished', 0}
  end
  if m[stage .. '.status'] == 'succeeded' then
    redis.call('XACK', k.stream, group, entry)
    return {'duplicate', 0}
  end
  local n = tonumber(m[stage .. '.attempts'] or '0') + 1
  if n > tonumber(a.max_deliveries) then
    n = n - 1
    local problem = cjson.decode(a.problem)
    local last = m[stage .. '.last_error']
    if last then problem['last_error'] = last end
    put(k.job, m, 'status', 'failed', 'error', cjson.encode(problem),
        stage .. '.status', 'failed', stage .. '.finished_at', a.now)
    redis.call('XADD', k.dead, 'MAXLEN', '~', a.dl_maxlen, '*', 'job_id', m['job_id'],
               'stage', stage, 'entry', entry, 'attempts', n, 'consumer', a.consumer, 'reason', last or '')
    redis.call('XACK', k.stream, group, entry)
    emit(m, k.events, a.maxlen)
    mark_ended(k.ended, 'failed', tonumber(a.ttl), k.job)
    return {'dead', n}
  end
  put(k.job, m, 'status', 'running', 'stage', stage, stage .. '.status', 'running',
      stage .. '.started_at', a.now, stage .. '.attempts', tostring(n))
  drop(k.job, m, stage .. '.finished_at')
  emit(m, k.events, a.maxlen)
  local stages = m['stages']
  local reply = {'run', n, stages, redis.call('GET', k.request)}
  for s in string.gmatch(stages or '', '[^,]+') do
    if s == stage then break end
    reply[#reply + 1] = redis.call('GET', a.out_prefix .. s)
  end
  reply[#reply + 1] = m['pipeline'] or ''
  return reply
end
"""

# KEYS: job, stream, events, dead-letter stream, request, ended
# ARGV: stage, group, entry id, max deliveries, now, dead-letter problem json, ttl, events maxlen,
#       dead-letter maxlen, consumer, output key prefix of the job ('<prefix>:job:<id>:out:')
# -> {'run', attempt, stages csv, request or false, output of each earlier stage or false, ...,
#     the job's pipeline ('' for a record written before pipelines had names)}
#    | {'dead', attempts} | {'duplicate'|'finished'|'gone', 0}
# (The inputs come back with the go-ahead: one round trip per attempt instead of two.)
BEGIN = (
    _PRELUDE
    + _BEGIN_FN
    + r"""
return begin(
  {job = KEYS[1], stream = KEYS[2], events = KEYS[3], dead = KEYS[4], request = KEYS[5], ended = KEYS[6]},
  {stage = ARGV[1], group = ARGV[2], entry = ARGV[3], max_deliveries = ARGV[4], now = ARGV[5],
   problem = ARGV[6], ttl = ARGV[7], maxlen = ARGV[8], dl_maxlen = ARGV[9], consumer = ARGV[10],
   out_prefix = ARGV[11]})
"""
)

# KEYS: stream, dead-letter stream
# ARGV: stage, group, consumer, max deliveries, dead-letter problem json, ttl, events maxlen,
#       dead-letter maxlen, job key prefix ('<prefix>:job:')
# -> {'begun', entry id, job id, <BEGIN's reply>...} | {'malformed', entry id} | {'none'}
# BEGIN for the entry this consumer was just delivered, sent right behind its blocking
# XREADGROUP on the same connection: Redis runs it as soon as the read returns, so the wake-up
# that delivers an entry brings its go-ahead and inputs too (one round trip fewer per stage).
# It begins the consumer's oldest pending entry: the worker reads new entries only when it has
# none pending, so that is the one just delivered (the worker checks, and otherwise takes the
# delivered one from its pending list next).  The job's keys are derived from its id, as
# ``Keys`` names them (single-instance Redis, as for the next stream in COMMIT).  The stage's
# started_at is Redis's clock here (sent before the read blocked, the worker cannot know when the
# entry came); the other timestamps are the workers' and the gateway's clocks.
BEGIN_DELIVERED = (
    _PRELUDE
    + _BEGIN_FN
    + r"""
local p = redis.call('XPENDING', KEYS[1], ARGV[2], '-', '+', 1, ARGV[3])
if #p == 0 then return {'none'} end
local entry = p[1][1]
local got = redis.call('XRANGE', KEYS[1], entry, entry)
local id = nil
if #got == 1 then
  local f = got[1][2]
  for i = 1, #f, 2 do
    if f[i] == 'job_id' then id = f[i + 1] end
  end
end
if not id then return {'malformed', entry} end
local job = ARGV[9] .. id
local reply = begin(
  {job = job, stream = KEYS[1], events = job .. ':events', dead = KEYS[2], request = job .. ':request',
   ended = job .. ':ended'},
  {stage = ARGV[1], group = ARGV[2], entry = entry, max_deliveries = ARGV[4], now = server_now(),
   problem = ARGV[5], ttl = ARGV[6], maxlen = ARGV[7], dl_maxlen = ARGV[8], consumer = ARGV[3],
   out_prefix = job .. ':out:'})
local out = {'begun', entry, id}
for i = 1, #reply do out[#out + 1] = reply[i] end
return out
"""
)

# KEYS: job, output, stream, events, stage metrics, ended
# ARGV: stage, group, entry id, attempt token, output json, now, ttl, events maxlen, stream prefix,
#       duration seconds, histogram bucket label, motion span ('<start>:<end>' of the motion
#       document inside the output json, or '')
# -> {'ok', next stage or ''} | {'fenced'|'duplicate'|'finished', ''}
COMMIT = (
    _PRELUDE
    + r"""
local stage, group, entry = ARGV[1], ARGV[2], ARGV[3]
local ttl = tonumber(ARGV[7])
local m = load(KEYS[1])
if m == nil or m[stage .. '.attempts'] ~= ARGV[4] then return {'fenced', ''} end
if m[stage .. '.status'] == 'succeeded' then
  redis.call('XACK', KEYS[3], group, entry)
  return {'duplicate', ''}
end
if m['status'] == 'failed' then
  redis.call('XACK', KEYS[3], group, entry)
  return {'finished', ''}
end
redis.call('SET', KEYS[2], ARGV[5], 'EX', ttl)
local nxt = next_stage(m, stage)
local change = {stage .. '.status', 'succeeded', stage .. '.finished_at', ARGV[6]}
if ARGV[12] ~= '' then
  change[#change + 1] = stage .. '.motion_span'
  change[#change + 1] = ARGV[12]
end
if nxt then
  change[#change + 1] = 'stage'
  change[#change + 1] = nxt
else
  change[#change + 1] = 'status'
  change[#change + 1] = 'succeeded'
end
put(KEYS[1], m, unpack(change))
drop(KEYS[1], m, stage .. '.last_error')
if nxt then redis.call('XADD', ARGV[9] .. nxt, '*', 'job_id', m['job_id']) end
redis.call('XACK', KEYS[3], group, entry)
redis.call('HINCRBY', KEYS[5], 'b:' .. ARGV[11], 1)
redis.call('HINCRBYFLOAT', KEYS[5], 'sum', ARGV[10])
emit(m, KEYS[4], ARGV[8])
if not nxt then mark_ended(KEYS[6], 'succeeded', ttl, KEYS[1]) end
return {'ok', nxt or ''}
"""
)

# KEYS: job, stream, events, ended
# ARGV: stage, group, entry id, attempt token, problem json, now, ttl, events maxlen
FAIL = (
    _PRELUDE
    + r"""
local stage = ARGV[1]
local m = load(KEYS[1])
if m == nil or m[stage .. '.attempts'] ~= ARGV[4] then return 'fenced' end
put(KEYS[1], m, 'status', 'failed', 'error', ARGV[5], stage .. '.status', 'failed',
    stage .. '.finished_at', ARGV[6])
redis.call('XACK', KEYS[2], ARGV[2], ARGV[3])
emit(m, KEYS[3], ARGV[8])
mark_ended(KEYS[4], 'failed', tonumber(ARGV[7]), KEYS[1])
return 'failed'
"""
)

# KEYS: job, rate key (the job's unused key when off); ARGV: output key prefix of the job
# ('<prefix>:job:<id>:out:'), rate limit
# -> {'ok', flat job hash, the last stage's output or false} | {'limited'}
# (GET /jobs/{id}/motion in one round trip: the rate count, the record and the result it points
# to; the output only when the job succeeded.)
RESULT = (
    _RATE
    + r"""
if over_rate(KEYS[2], ARGV[2]) then return {'limited'} end
local flat = redis.call('HGETALL', KEYS[1])
local status, stages = nil, nil
for i = 1, #flat, 2 do
  if flat[i] == 'status' then status = flat[i + 1] elseif flat[i] == 'stages' then stages = flat[i + 1] end
end
if status ~= 'succeeded' or not stages then
  return {'ok', flat, false}
end
local final = nil
for s in string.gmatch(stages, '[^,]+') do final = s end
return {'ok', flat, redis.call('GET', ARGV[1] .. final)}
"""
)

# KEYS: rate key -> the caller's count in this window (for requests counted on their own)
HIT = r"""
local n = redis.call('INCR', KEYS[1])
if n == 1 then redis.call('EXPIRE', KEYS[1], 120) end
return n
"""

# KEYS: job, rate key (the job's unused key when off); ARGV: rate limit -> {'ok', flat job hash} | {'limited'}
STATUS = (
    _RATE
    + r"""
if over_rate(KEYS[2], ARGV[1]) then return {'limited'} end
return {'ok', redis.call('HGETALL', KEYS[1])}
"""
)

# KEYS: job, events, rate key (the job's unused key when off); ARGV: after (an event id, '0-0' for all), count,
# rate limit -> {'ok', job exists (1|0), id, data, id, data, ...} | {'limited'}
# (The start of GET /jobs/{id}/events: the rate count and the stored events after ``after``; the
# record is looked at only when there are none.)
EVENTS = (
    _RATE
    + r"""
if over_rate(KEYS[3], ARGV[3]) then return {'limited'} end
local start = '-'
if ARGV[1] ~= '0-0' then start = '(' .. ARGV[1] end
local got = redis.call('XRANGE', KEYS[2], start, '+', 'COUNT', tonumber(ARGV[2]))
local reply = {'ok', 1}
if #got == 0 then reply[2] = redis.call('EXISTS', KEYS[1]) end
for _, e in ipairs(got) do
  reply[#reply + 1] = e[1]
  local f = e[2]
  for i = 1, #f, 2 do
    if f[i] == 'data' then reply[#reply + 1] = f[i + 1] end
  end
end
return reply
"""
)

# KEYS: stream; ARGV: group, consumer, entry id.  Resets the entry's idle time only while this
# consumer still owns it: a plain XCLAIM would steal an entry that another replica reclaimed.
HEARTBEAT = r"""
local p = redis.call('XPENDING', KEYS[1], ARGV[1], ARGV[3], ARGV[3], 1)
if #p == 1 and p[1][2] == ARGV[2] then
  redis.call('XCLAIM', KEYS[1], ARGV[1], ARGV[2], 0, ARGV[3], 'JUSTID')
  return 1
end
return 0
"""

# KEYS: stream.  Drops only entries older than every group's oldest pending and last-delivered
# entry, so nothing pending or not yet delivered is ever trimmed.  No group yet: no trim.
TRIM = r"""
local function older(a, b)
  local am, as = string.match(a, '(%d+)-(%d+)')
  local bm, bs = string.match(b, '(%d+)-(%d+)')
  am, as, bm, bs = tonumber(am), tonumber(as), tonumber(bm), tonumber(bs)
  return am < bm or (am == bm and as < bs)
end
if redis.call('EXISTS', KEYS[1]) == 0 then return 0 end
local groups = redis.call('XINFO', 'GROUPS', KEYS[1])
if #groups == 0 then return 0 end
local floor = nil
for _, g in ipairs(groups) do
  local m = {}
  for i = 1, #g, 2 do m[g[i]] = g[i + 1] end
  local keep = m['last-delivered-id']
  if tonumber(m['pending']) > 0 then
    local summary = redis.call('XPENDING', KEYS[1], m['name'])
    if older(summary[2], keep) then keep = summary[2] end
  end
  if floor == nil or older(keep, floor) then floor = keep end
end
return redis.call('XTRIM', KEYS[1], 'MINID', floor)
"""

# KEYS: stream; ARGV: group, consumer, min idle ms, cursor -> {next cursor, {claimed ids}}.
# (A script, because redis-py's parsing of the JUSTID reply drops the cursor.)
AUTOCLAIM = r"""
local reply = redis.call('XAUTOCLAIM', KEYS[1], ARGV[1], ARGV[2], ARGV[3], ARGV[4], 'COUNT', 1, 'JUSTID')
return {reply[1], reply[2]}
"""
