"""SICK LMS200 laser range finder: telegram protocol, serial driver, software emulator, data correction.

``protocol`` is pure (bytes in, frozen records out); ``driver`` talks to a device through pyserial;
``emulator`` is a software LMS200 on a pseudo-terminal; ``tilt`` is the paper's Sec. 3.2 correction
for a tilted scanner. TL below means SICK's "Telegrams for Configuring and Operating the LMS2xx"
(8007954/Q501, 2006-08) with its page numbers.
"""

from __future__ import annotations
