-- The site's history: every robot's runs and events, each kept once per
-- (robot, origin, gateway_id), the gateway's own id in the file named by origin.
CREATE TABLE runs (
    id BIGSERIAL PRIMARY KEY,
    robot TEXT NOT NULL,
    origin TEXT NOT NULL,
    gateway_id BIGINT NOT NULL,
    started_by TEXT NOT NULL,
    started_ms BIGINT NOT NULL,
    started_offset INTEGER NOT NULL,
    ended_ms BIGINT,
    ended_offset INTEGER,
    outcome TEXT,
    reason TEXT,
    actions BIGINT NOT NULL,
    bumps BIGINT NOT NULL,
    tiles_cleaned INTEGER NOT NULL,
    tiles_reachable INTEGER NOT NULL,
    duration_ms BIGINT,
    map TEXT,
    path TEXT NOT NULL,
    UNIQUE (robot, origin, gateway_id)
);
-- Pages newest first: of the site, of one robot, of one outcome; and retention.
CREATE INDEX runs_by_time ON runs (started_ms DESC, id DESC);
CREATE INDEX runs_by_robot ON runs (robot, started_ms DESC, id DESC);
CREATE INDEX runs_by_outcome ON runs (outcome, started_ms DESC, id DESC);

CREATE TABLE events (
    id BIGSERIAL PRIMARY KEY,
    robot TEXT NOT NULL,
    origin TEXT NOT NULL,
    gateway_id BIGINT NOT NULL,
    wall_ms BIGINT NOT NULL,
    wall_offset INTEGER NOT NULL,
    gateway_ms BIGINT NOT NULL,
    warning BOOLEAN NOT NULL,
    text TEXT NOT NULL,
    gateway_run BIGINT,
    UNIQUE (robot, origin, gateway_id)
);
CREATE INDEX events_by_time ON events (wall_ms DESC, id DESC);
CREATE INDEX events_by_robot ON events (robot, wall_ms DESC, id DESC);
CREATE INDEX events_of_run ON events (robot, origin, gateway_run, gateway_id)
    WHERE gateway_run IS NOT NULL;
