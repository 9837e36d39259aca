# The site-specific part of the front cache: the edges behind it, who may purge, the
# director. nerfhub.vcl includes this file by name (varnishd -p vcl_path=DIR:... decides
# which copy); edit the addresses here, not in nerfhub.vcl. The tests write their own copy
# with free loopback ports (tests/deploy/topology.py).
#
# Two edges (`nerfhub serve --origin URL --cache-dir D --port 8081` and `--port 8082`).
# /healthz answers 200 while an edge runs; two failed probes of three mark it sick, and
# the shard director then sends its keys to the other edge.

backend edge1 {
    .host = "127.0.0.1";
    .port = "8081";
    .connect_timeout = 2s;
    .first_byte_timeout = 35s;  # an edge waits up to 30 s for its origin
    .between_bytes_timeout = 35s;
    .probe = {
        .url = "/healthz";
        .interval = 1s;
        .timeout = 1s;
        .window = 3;
        .threshold = 2;
        .initial = 2;
    }
}

backend edge2 {
    .host = "127.0.0.1";
    .port = "8082";
    .connect_timeout = 2s;
    .first_byte_timeout = 35s;
    .between_bytes_timeout = 35s;
    .probe = {
        .url = "/healthz";
        .interval = 1s;
        .timeout = 1s;
        .window = 3;
        .threshold = 2;
        .initial = 2;
    }
}

# Who may send PURGE and BAN (loopback: the operator on the cache host).
acl purgers {
    "127.0.0.1";
    "::1";
}

sub vcl_init {
    # Consistent hashing by URL: each blob is filled by one edge, so the edges' caches
    # add up instead of each holding everything; a sick edge's keys move to the next one.
    new edges = directors.shard();
    edges.add_backend(edge1);
    edges.add_backend(edge2);
    edges.reconfigure();
}
