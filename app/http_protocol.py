"""uvicorn's httptools protocol, answering an upgrade offer it does not take as plain HTTP/1.1.

Java's HttpClient (and Spring's RestClient over it) offers a cleartext HTTP/2 upgrade on every
request: `Connection: Upgrade, HTTP2-Settings`, `Upgrade: h2c`, `HTTP2-Settings: ...`. A server
may ignore the offer and answer in HTTP/1.1 (RFC 9110, section 7.8). httptools' parser (llhttp)
instead takes the offer as accepted: the message ends with its head, the body is never parsed,
and uvicorn hands the app an empty body (uvicorn issue 2722), so every POST from such a client
was a 422 "Invalid JSON".

Here a head that carries an offer is parsed again without it. The parser stops after the head
(`HttpParserUpgrade` says where) and what its callbacks saw of that request is set aside; a new
parser is then fed the same head with the `Upgrade` and `HTTP2-Settings` headers and their
`Connection` tokens taken out, followed by the bytes after the head. From there the request, its
body (with a Content-Length or chunked) and the requests after it on the connection go the
ordinary way. A WebSocket upgrade is left to uvicorn (the service has no WebSocket route, so it
is refused as before), and so is CONNECT, which llhttp treats as an upgrade whatever its headers.

A request without an offer costs one check of a flag the parser has already set: the service
keeps httptools' speed (h11 answers these requests too, but costs the quote path more; see
docs/service.md, "HTTP clients and the documentation pages").
"""

from __future__ import annotations

import httptools
from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

# What an offer adds to a request: dropped from the head, and from `Connection`'s tokens.
_OFFER_HEADERS = frozenset({b"upgrade", b"http2-settings"})


class UpgradeIgnoringProtocol(HttpToolsProtocol):
    """HttpToolsProtocol that serves a request offering an upgrade as if it offered none."""

    # True from a head that offers an upgrade to be ignored until it is parsed again.
    _ignoring_offer = False

    def data_received(self, data: bytes) -> None:
        self._unset_keepalive_if_required()
        # A loop, not recursion: pipelined requests in one read may each carry an offer.
        while True:
            try:
                self.parser.feed_data(data)
            except httptools.HttpParserError:
                msg = "Invalid HTTP request received."
                self.logger.warning(msg)
                self.send_400_response(msg)
            except httptools.HttpParserUpgrade as upgrade:
                if self._ignoring_offer:
                    data = self._head_without_offer() + data[upgrade.args[0] :]
                    self._ignoring_offer = False
                    self.parser = _request_parser(self)
                    continue
                if self._should_upgrade():
                    self.handle_websocket_upgrade()
                else:
                    self._unsupported_upgrade_warning()
            return

    def on_headers_complete(self) -> None:
        if (
            self.parser.should_upgrade()
            and not self._should_upgrade()
            and self.parser.get_method() != b"CONNECT"
        ):
            # No request cycle yet: it starts when the head is parsed again without the offer.
            self._ignoring_offer = True
            return
        super().on_headers_complete()

    def on_body(self, body: bytes) -> None:
        if not self._ignoring_offer:
            super().on_body(body)

    def on_message_complete(self) -> None:
        if not self._ignoring_offer:
            super().on_message_complete()

    def _head_without_offer(self) -> bytes:
        """The request's head as received, less the upgrade offer (names in lower case, as the
        app sees them anyway)."""
        version = self.parser.get_http_version().encode("ascii")
        head = [self.parser.get_method(), b" ", self.url, b" HTTP/", version, b"\r\n"]
        for name, value in self.headers:
            if name in _OFFER_HEADERS:
                continue
            if name == b"connection":
                tokens = [
                    token
                    for token in value.split(b",")
                    if token.strip().lower() not in _OFFER_HEADERS
                ]
                if not any(token.strip() for token in tokens):
                    continue
                value = b",".join(tokens)
            head += [name, b": ", value, b"\r\n"]
        head.append(b"\r\n")
        return b"".join(head)


def _request_parser(protocol: HttpToolsProtocol) -> httptools.HttpRequestParser:
    """A parser as HttpToolsProtocol makes one."""
    parser = httptools.HttpRequestParser(protocol)
    # uvicorn's setting (httptools >= 0.6.3): answer the first of pipelined requests after
    # one that closes the connection.
    parser.set_dangerous_leniencies(lenient_data_after_close=True)
    return parser
