#
# nerfhub's front cache: Varnish 7.1 (Debian's `varnish`) in front of nerfhub edges.
# docs/deploy.md runs it; docs/serving.md § "Caches in front" is the contract it relies on.
#
#   varnishd -F -n WORKDIR -a 127.0.0.1:8000 -p vcl_path=/etc/nerfhub/varnish \
#            -f /etc/nerfhub/varnish/nerfhub.vcl -s malloc,1g
#
# What it caches:
#   /assets/SHA256   immutable blobs (max-age one year): one object per blob, shared by
#                    everyone; single byte ranges are cut from the cached object by Varnish;
#                    the rest of RFC 9110 (multipart ranges, If-Range, If-Match, ...) is
#                    passed to the edges, which implement all of it.
#   /scenes/NAME     negotiated manifests (max-age 60): keyed on the viewer context
#                    NORMALIZED to the server's buckets (sub nerfhub_context), so equivalent
#                    contexts share one object and different ones never meet. A request the
#                    VCL cannot normalize (a malformed value) is passed to an edge, which
#                    answers its 400; nothing is cached for it.
#   the rest         as the edges' Cache-Control says (no-store / no-cache: not cached).
#
# Invalidation (from the `purgers` ACL only, else 403):
#   PURGE /assets/SHA256        drop one blob
#   PURGE /scenes/NAME          drop every cached manifest of NAME (all contexts and pins)
#                               and its cameras (a ban)
#   BAN / + NeRF-Ban-Path: RE   drop every object whose path (and query) matches RE,
#                               e.g. "^/" for everything (a lurker-friendly ban)
#
vcl 4.1;

import std;
import directors;

# The edges, the `purgers` ACL and the `edges` shard director.
include "backends.vcl";

# -- client side --------------------------------------------------------------------------
sub vcl_recv {
    # Internal headers are ours alone: a client cannot choose its cache key.
    unset req.http.NeRF-Context;
    unset req.http.X-Nerfhub-Url;
    set req.backend_hint = edges.backend(resolve=LAZY);

    if (req.method == "PURGE" || req.method == "BAN") {
        call nerfhub_invalidate;
    }
    # A stale object only when no edge is healthy (RFC 9111 §4.2.4: a cache may serve
    # stale when it is disconnected); with a healthy edge every expired object is
    # refetched before it is served.
    if (std.healthy(req.backend_hint)) {
        set req.grace = 0s;
    }
    if (req.method != "GET" && req.method != "HEAD") {
        return (pass);  # LUT reports, admin commands, CORS preflights: the edge answers
    }
    if (req.http.Authorization) {
        return (pass);  # /admin/*
    }
    if (req.url ~ "^/assets/") {
        call nerfhub_asset;
    } elsif (req.url ~ "^/scenes/[^/?]+(\?|$)") {
        call nerfhub_context;
    }
    # nerfhub sets no cookies and reads none: a browser's cookies for the site must not
    # make every blob a pass.
    unset req.http.Cookie;
}

sub nerfhub_asset {
    # RFC 9110 §14.2: GET is the only method with range handling; HEAD ignores Range (and
    # so If-Range), and is then an ordinary hit.
    if (req.method == "HEAD") {
        unset req.http.Range;
        unset req.http.If-Range;
    }
    # Varnish answers Range from the cached object for one simple range. Every other range
    # form (several ranges, other units, odd syntax) is piped to an edge, whose answer
    # follows RFC 9110 §14 row for row (tests/server/test_conditional.py): piped, not
    # passed, because Varnish checks a passed 206/416 against a Range it can parse itself
    # and fails the fetch otherwise. The validators Varnish does not evaluate (If-Match,
    # If-Unmodified-Since, If-Range; §13) are passed.
    if (req.http.Range && req.http.Range !~ "^bytes=([0-9]{1,15}-[0-9]{0,15}|-[0-9]{1,15})$") {
        return (pipe);
    }
    # bytes=9-0 is invalid, so ignored (200) by the edge; Varnish would answer 416
    if (req.http.Range ~ "^bytes=[0-9]+-[0-9]+$"
        && std.integer(regsub(req.http.Range, "^bytes=([0-9]+)-.*$", "\1"), 0)
           > std.integer(regsub(req.http.Range, "^.*-([0-9]+)$", "\1"), 0)) {
        return (pipe);
    }
    # the empty blob: a suffix range is served whole (200), other ranges are 416; Varnish
    # answers 416 to all of them
    if (req.http.Range && req.url ~ "^/assets/e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855") {
        return (pipe);
    }
    # Varnish evaluates If-None-Match with one entity tag; "*" and lists go to the edge
    if (req.http.If-None-Match && req.http.If-None-Match !~ {"^(W/)?"[^",]*"$"}) {
        return (pass);
    }
    if (req.http.If-Match || req.http.If-Unmodified-Since || req.http.If-Range) {
        return (pass);
    }
}

# The viewer context of GET /scenes/NAME, validated and snapped to the server's buckets
# exactly as server/context.py does (the module docstring there is the specification):
# the query parameters device / qtol / fps win over the NeRF-* headers; defaults are
# 0 dB and 30 fps; tolerance rounds down, fps up, downlink down, RTT up. The result:
#   * the NeRF-* and Client Hint headers rewritten to their bucket values (absent when
#     the default), so the server's `Vary` compares bucket values, never raw ones;
#   * the context params moved out of the URL (only ?variant= stays);
#   * req.http.NeRF-Context = the server's Context.cache_key(), hashed into the object's
#     key. The server sends its own key back as NeRF-Context; vcl_backend_response keeps
#     nothing whose two keys differ.
# Anything this sub cannot parse is passed to the edge untouched (its 400 says why).
sub nerfhub_context {
    set req.http.X-Nerfhub-Query = regsub(req.url, "^[^?]*\??", "");
    if (req.http.X-Nerfhub-Query != "") {
        if (req.http.X-Nerfhub-Query !~ "^(device|qtol|fps|variant)=[^&%+#]{1,128}(&(device|qtol|fps|variant)=[^&%+#]{1,128})*$"
            || req.http.X-Nerfhub-Query ~ "(^|&)(device|qtol|fps|variant)=(.*&)?\2=") {
            call nerfhub_context_unparsed;
        }
    }
    # The raw values: a query parameter wins over its header (server/context.py).
    if (req.http.X-Nerfhub-Query ~ "(^|&)device=") {
        set req.http.X-Nerfhub-D = regsub(req.http.X-Nerfhub-Query, "^(.*&)?device=([^&]*).*$", "\2");
    } elsif (req.http.NeRF-Device-Class) {
        set req.http.X-Nerfhub-D = req.http.NeRF-Device-Class;
    }
    if (req.http.X-Nerfhub-Query ~ "(^|&)qtol=") {
        set req.http.X-Nerfhub-Q = regsub(req.http.X-Nerfhub-Query, "^(.*&)?qtol=([^&]*).*$", "\2");
    } elsif (req.http.NeRF-Quality-Tolerance) {
        set req.http.X-Nerfhub-Q = req.http.NeRF-Quality-Tolerance;
    }
    if (req.http.X-Nerfhub-Query ~ "(^|&)fps=") {
        set req.http.X-Nerfhub-F = regsub(req.http.X-Nerfhub-Query, "^(.*&)?fps=([^&]*).*$", "\2");
    } elsif (req.http.NeRF-FPS-Target) {
        set req.http.X-Nerfhub-F = req.http.NeRF-FPS-Target;
    }

    # Device class: case-folded, [a-z0-9][a-z0-9-]{0,47} (cache/lut.py DEVICE_CLASS).
    if (req.http.X-Nerfhub-D) {
        set req.http.X-Nerfhub-D = std.tolower(req.http.X-Nerfhub-D);
        if (req.http.X-Nerfhub-D !~ "^[a-z0-9][a-z0-9-]{0,47}$") {
            call nerfhub_context_unparsed;
        }
    }
    # Quality tolerance, dB in [0, 100], rounded DOWN to 0/0.5/1/2/3/5/10.
    if (req.http.X-Nerfhub-Q) {
        if (req.http.X-Nerfhub-Q !~ "^[0-9]{1,6}(\.[0-9]{1,6})?$"
            || std.real(req.http.X-Nerfhub-Q, 1000.0) > 100.0) {
            call nerfhub_context_unparsed;
        }
        if (std.real(req.http.X-Nerfhub-Q, 0.0) >= 10.0) {
            set req.http.X-Nerfhub-Q = "10";
        } elsif (std.real(req.http.X-Nerfhub-Q, 0.0) >= 5.0) {
            set req.http.X-Nerfhub-Q = "5";
        } elsif (std.real(req.http.X-Nerfhub-Q, 0.0) >= 3.0) {
            set req.http.X-Nerfhub-Q = "3";
        } elsif (std.real(req.http.X-Nerfhub-Q, 0.0) >= 2.0) {
            set req.http.X-Nerfhub-Q = "2";
        } elsif (std.real(req.http.X-Nerfhub-Q, 0.0) >= 1.0) {
            set req.http.X-Nerfhub-Q = "1";
        } elsif (std.real(req.http.X-Nerfhub-Q, 0.0) >= 0.5) {
            set req.http.X-Nerfhub-Q = "0.5";
        } else {
            set req.http.X-Nerfhub-Q = "0";
        }
    } else {
        set req.http.X-Nerfhub-Q = "0";
    }
    # FPS target in (0, 1000], rounded UP to 15/24/30/45/60/90/120 (above 120: 120).
    if (req.http.X-Nerfhub-F) {
        if (req.http.X-Nerfhub-F !~ "^[0-9]{1,6}(\.[0-9]{1,6})?$"
            || std.real(req.http.X-Nerfhub-F, 0.0) <= 0.0
            || std.real(req.http.X-Nerfhub-F, 0.0) > 1000.0) {
            call nerfhub_context_unparsed;
        }
        if (std.real(req.http.X-Nerfhub-F, 0.0) <= 15.0) {
            set req.http.X-Nerfhub-F = "15";
        } elsif (std.real(req.http.X-Nerfhub-F, 0.0) <= 24.0) {
            set req.http.X-Nerfhub-F = "24";
        } elsif (std.real(req.http.X-Nerfhub-F, 0.0) <= 30.0) {
            set req.http.X-Nerfhub-F = "30";
        } elsif (std.real(req.http.X-Nerfhub-F, 0.0) <= 45.0) {
            set req.http.X-Nerfhub-F = "45";
        } elsif (std.real(req.http.X-Nerfhub-F, 0.0) <= 60.0) {
            set req.http.X-Nerfhub-F = "60";
        } elsif (std.real(req.http.X-Nerfhub-F, 0.0) <= 90.0) {
            set req.http.X-Nerfhub-F = "90";
        } else {
            set req.http.X-Nerfhub-F = "120";
        }
    } else {
        set req.http.X-Nerfhub-F = "30";
    }
    # Save-Data: on / off (case-insensitive); off is the same as absent.
    if (req.http.Save-Data) {
        set req.http.X-Nerfhub-S = std.tolower(req.http.Save-Data);
        if (req.http.X-Nerfhub-S != "on" && req.http.X-Nerfhub-S != "off") {
            call nerfhub_context_unparsed;
        }
    }
    # Downlink, Mbit/s, rounded DOWN to 0.05/0.25/0.5/1/2.5/5/10/50 (below 0.05: 0.05).
    if (req.http.Downlink) {
        if (req.http.Downlink !~ "^[0-9]{1,6}(\.[0-9]{1,6})?$") {
            call nerfhub_context_unparsed;
        }
        if (std.real(req.http.Downlink, 0.0) >= 50.0) {
            set req.http.X-Nerfhub-BW = "50";
        } elsif (std.real(req.http.Downlink, 0.0) >= 10.0) {
            set req.http.X-Nerfhub-BW = "10";
        } elsif (std.real(req.http.Downlink, 0.0) >= 5.0) {
            set req.http.X-Nerfhub-BW = "5";
        } elsif (std.real(req.http.Downlink, 0.0) >= 2.5) {
            set req.http.X-Nerfhub-BW = "2.5";
        } elsif (std.real(req.http.Downlink, 0.0) >= 1.0) {
            set req.http.X-Nerfhub-BW = "1";
        } elsif (std.real(req.http.Downlink, 0.0) >= 0.5) {
            set req.http.X-Nerfhub-BW = "0.5";
        } elsif (std.real(req.http.Downlink, 0.0) >= 0.25) {
            set req.http.X-Nerfhub-BW = "0.25";
        } else {
            set req.http.X-Nerfhub-BW = "0.05";
        }
    }
    # RTT, whole ms, rounded UP to 50/100/200/400/800/1600/3200 (above: 3200).
    if (req.http.RTT) {
        if (req.http.RTT !~ "^[0-9]{1,7}$") {
            call nerfhub_context_unparsed;
        }
        if (std.integer(req.http.RTT, 0) <= 50) {
            set req.http.X-Nerfhub-RTT = "50";
        } elsif (std.integer(req.http.RTT, 0) <= 100) {
            set req.http.X-Nerfhub-RTT = "100";
        } elsif (std.integer(req.http.RTT, 0) <= 200) {
            set req.http.X-Nerfhub-RTT = "200";
        } elsif (std.integer(req.http.RTT, 0) <= 400) {
            set req.http.X-Nerfhub-RTT = "400";
        } elsif (std.integer(req.http.RTT, 0) <= 800) {
            set req.http.X-Nerfhub-RTT = "800";
        } elsif (std.integer(req.http.RTT, 0) <= 1600) {
            set req.http.X-Nerfhub-RTT = "1600";
        } else {
            set req.http.X-Nerfhub-RTT = "3200";
        }
    }
    # ECT: slow-2g / 2g / 3g / 4g; it counts only when it fills a missing Downlink or RTT.
    if (req.http.ECT) {
        set req.http.X-Nerfhub-ECT = std.tolower(req.http.ECT);
        if (req.http.X-Nerfhub-ECT !~ "^(slow-2g|2g|3g|4g)$") {
            call nerfhub_context_unparsed;
        }
        if (req.http.X-Nerfhub-BW && req.http.X-Nerfhub-RTT) {
            unset req.http.X-Nerfhub-ECT;
        }
    }
    # Device-Memory takes no part in the decision nor in Vary; it is only validated here,
    # so that a malformed one still meets the edge's 400 rather than a cached 200.
    if (req.http.Device-Memory && req.http.Device-Memory !~ "^[0-9]{1,6}(\.[0-9]{1,6})?$") {
        call nerfhub_context_unparsed;
    }

    # Every value parsed: rewrite the request into its normal form.
    if (req.http.X-Nerfhub-Query ~ "(^|&)variant=") {
        set req.url = regsub(req.url, "\?.*$", "") + "?variant="
            + regsub(req.http.X-Nerfhub-Query, "^(.*&)?variant=([^&]*).*$", "\2");
    } else {
        set req.url = regsub(req.url, "\?.*$", "");
    }
    set req.http.NeRF-Quality-Tolerance = req.http.X-Nerfhub-Q;
    set req.http.NeRF-FPS-Target = req.http.X-Nerfhub-F;
    set req.http.NeRF-Context = ";q=" + req.http.X-Nerfhub-Q + ";f=" + req.http.X-Nerfhub-F;
    if (req.http.X-Nerfhub-D) {
        set req.http.NeRF-Device-Class = req.http.X-Nerfhub-D;
        set req.http.NeRF-Context = "d=" + req.http.X-Nerfhub-D + req.http.NeRF-Context;
    } else {
        unset req.http.NeRF-Device-Class;
        set req.http.NeRF-Context = "d=-" + req.http.NeRF-Context;
    }
    if (req.http.X-Nerfhub-S == "on") {
        set req.http.Save-Data = "on";
        set req.http.NeRF-Context = req.http.NeRF-Context + ";s=1";
    } else {
        unset req.http.Save-Data;
        set req.http.NeRF-Context = req.http.NeRF-Context + ";s=0";
    }
    if (req.http.X-Nerfhub-BW) {
        set req.http.Downlink = req.http.X-Nerfhub-BW;
        set req.http.NeRF-Context = req.http.NeRF-Context + ";bw=" + req.http.X-Nerfhub-BW;
    } else {
        set req.http.NeRF-Context = req.http.NeRF-Context + ";bw=-";
    }
    if (req.http.X-Nerfhub-RTT) {
        set req.http.RTT = req.http.X-Nerfhub-RTT;
        set req.http.NeRF-Context = req.http.NeRF-Context + ";rtt=" + req.http.X-Nerfhub-RTT;
    } else {
        set req.http.NeRF-Context = req.http.NeRF-Context + ";rtt=-";
    }
    if (req.http.X-Nerfhub-ECT) {
        set req.http.ECT = req.http.X-Nerfhub-ECT;
        set req.http.NeRF-Context = req.http.NeRF-Context + ";ect=" + req.http.X-Nerfhub-ECT;
    } else {
        unset req.http.ECT;
        set req.http.NeRF-Context = req.http.NeRF-Context + ";ect=-";
    }
    call nerfhub_context_clean;
}

sub nerfhub_context_clean {
    unset req.http.X-Nerfhub-Query;
    unset req.http.X-Nerfhub-D;
    unset req.http.X-Nerfhub-Q;
    unset req.http.X-Nerfhub-F;
    unset req.http.X-Nerfhub-S;
    unset req.http.X-Nerfhub-BW;
    unset req.http.X-Nerfhub-RTT;
    unset req.http.X-Nerfhub-ECT;
}

sub nerfhub_context_unparsed {
    # The request goes to the edge exactly as the client sent it.
    call nerfhub_context_clean;
    return (pass);
}

sub nerfhub_invalidate {
    if (client.ip !~ purgers) {
        return (synth(403, "PURGE and BAN are accepted only from the purgers ACL"));
    }
    if (req.method == "PURGE" && req.url ~ "^/scenes/") {
        set req.http.X-Nerfhub-Scene = regsub(req.url, "^/scenes/([^/?]*).*$", "\1");
        if (req.http.X-Nerfhub-Scene !~ "^[a-z0-9][a-z0-9._-]{0,63}$") {
            return (synth(400, "PURGE /scenes/NAME: NAME is not a scene name"));
        }
        # Every context and pin of the scene, and its cameras; "." in a name is literal.
        if (std.ban("obj.http.X-Nerfhub-Url ~ ^/scenes/"
                + regsuball(req.http.X-Nerfhub-Scene, "\.", "[.]") + "(/|[?]|$)")) {
            return (synth(200, "Banned"));
        }
        std.log("nerfhub: ban failed: " + std.ban_error());
        return (synth(500, "Ban failed"));
    }
    if (req.method == "PURGE") {
        return (purge);
    }
    if (!req.http.NeRF-Ban-Path || req.http.NeRF-Ban-Path ~ {"[\s"\\]"}) {
        return (synth(400, "BAN needs NeRF-Ban-Path: a regular expression on the path, without spaces, quotes or backslashes"));
    }
    # (std.ban takes the expression as it is: no quotes around the regular expression)
    if (std.ban("obj.http.X-Nerfhub-Url ~ " + req.http.NeRF-Ban-Path)) {
        return (synth(200, "Banned"));
    }
    std.log("nerfhub: ban failed: " + std.ban_error());
    return (synth(400, "BAN: NeRF-Ban-Path is not a valid regular expression"));
}

sub vcl_hash {
    if (req.http.NeRF-Context) {
        hash_data(req.http.NeRF-Context);
    }
    # the built-in vcl_hash adds the URL and the Host
}

sub vcl_deliver {
    if (obj.uncacheable) {
        set resp.http.X-Cache = "PASS";
    } elsif (obj.hits > 0) {
        set resp.http.X-Cache = "HIT";
    } else {
        set resp.http.X-Cache = "MISS";
    }
    unset resp.http.X-Nerfhub-Url;
}

sub vcl_synth {
    set resp.http.Content-Type = "application/json";
    set resp.http.Cache-Control = "no-store";
    if (resp.status < 400) {
        set resp.body = {"{"status": "} + resp.status + {", "result": "} + {"""}
            + resp.reason + {"""} + "}";
    } else {
        set resp.body = {"{"error": {"status": "} + resp.status + {", "message": "} + {"""}
            + resp.reason + {"""} + "}}";
    }
    return (deliver);
}

# -- backend side -------------------------------------------------------------------------
sub vcl_backend_fetch {
    # The same edge for the same URL; a retry goes to the next one on the ring.
    set bereq.backend = edges.backend(by=URL, alt=bereq.retries);
}

sub vcl_backend_response {
    # A 5xx from one edge (its origin away, nothing cached there) may be a hit on the other.
    if (beresp.status >= 500 && bereq.retries == 0
        && (bereq.method == "GET" || bereq.method == "HEAD")) {
        return (retry);
    }
    # For bans: they test objects, not requests, so the URL rides along on the object.
    set beresp.http.X-Nerfhub-Url = bereq.url;
    if (bereq.http.NeRF-Context && beresp.status == 200
        && beresp.http.NeRF-Context != bereq.http.NeRF-Context) {
        # Our buckets and the server's disagree (a changed server, a stale VCL): this
        # answer is right for this request but must not be stored under our key.
        std.log("nerfhub: context key mismatch: cache " + bereq.http.NeRF-Context
            + " server " + beresp.http.NeRF-Context);
        set beresp.http.X-Nerfhub-Key-Mismatch = bereq.http.NeRF-Context;
        set beresp.uncacheable = true;
        set beresp.ttl = 0s;
        return (deliver);
    }
    if (beresp.status == 200 || beresp.status == 206) {
        # kept past its max-age, and served then only while no edge is healthy (vcl_recv)
        set beresp.grace = 24h;
    }
}

sub vcl_backend_error {
    if (bereq.retries == 0 && (bereq.method == "GET" || bereq.method == "HEAD")) {
        return (retry);
    }
    set beresp.http.Content-Type = "application/json";
    set beresp.http.Cache-Control = "no-store";
    set beresp.body = {"{"error": {"status": "} + beresp.status
        + {", "message": "no nerfhub edge answered"} + {"""} + "}}";
    return (deliver);
}
