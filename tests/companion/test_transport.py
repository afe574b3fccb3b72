"""Link URLs: MAVSDK forms and pymavlink forms."""

import pytest

from companion.errors import LinkError
from companion.transport import Endpoint, parse_url


@pytest.mark.parametrize(("url", "ep"), [
    ("udpin://0.0.0.0:14540", Endpoint("udpin", "0.0.0.0", 14540)),
    ("udp://:14540", Endpoint("udpin", "0.0.0.0", 14540)),  # MAVSDK's older listen form
    ("udpin:0.0.0.0:14550", Endpoint("udpin", "0.0.0.0", 14550)),  # pymavlink
    ("udp:127.0.0.1:14550", Endpoint("udpin", "127.0.0.1", 14550)),  # pymavlink udp = listen
    ("udpout://192.168.1.10:14550", Endpoint("udpout", "192.168.1.10", 14550)),
    ("udpout:10.0.0.2:14550", Endpoint("udpout", "10.0.0.2", 14550)),
    ("tcpout://127.0.0.1:5760", Endpoint("tcpout", "127.0.0.1", 5760)),
    ("tcp://127.0.0.1:5760", Endpoint("tcpout", "127.0.0.1", 5760)),
    ("tcp:127.0.0.1:5760", Endpoint("tcpout", "127.0.0.1", 5760)),
    ("tcpin://0.0.0.0:5760", Endpoint("tcpin", "0.0.0.0", 5760)),
    ("serial:///dev/ttyAMA0:921600", Endpoint("serial", path="/dev/ttyAMA0", baud=921600)),
    ("serial:///dev/ttyACM0", Endpoint("serial", path="/dev/ttyACM0", baud=57600)),
    ("/dev/ttyUSB0", Endpoint("serial", path="/dev/ttyUSB0", baud=57600)),
    ("/dev/ttyUSB0,115200", Endpoint("serial", path="/dev/ttyUSB0", baud=115200)),
])
def test_parse_url(url, ep):
    assert parse_url(url) == ep


@pytest.mark.parametrize("url", ["", "http://x:1", "udpout://:14550", "udpin://h:99999",
                                 "serial:///dev/ttyS0:12345", "tcpout://host"])
def test_bad_urls(url):
    with pytest.raises(LinkError):
        parse_url(url)
