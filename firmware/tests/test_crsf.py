"""CRSF parser against frames built from the CRSF spec (ExpressLRS crsf_protocol.h layouts)."""

from airpulse_fw import crsf


def test_crc8_dvb_s2_check_value():
    assert crsf.crc8_dvb_s2(b'123456789') == 0xBC


def test_channels_packing_round_trip_and_us_scale():
    ticks = [172, 992, 1811, 0, 2047, 500, 1000, 1500] + list(range(100, 900, 100))
    payload = crsf.pack_channels(ticks)
    assert len(payload) == 22 and crsf.unpack_channels(payload) == ticks
    # 11 bits LSB first: channel 0 = bits 0..10
    assert payload[0] == 172 & 0xFF and payload[1] & 0x07 == 172 >> 8
    assert crsf.ticks_to_us(172) == 988 and crsf.ticks_to_us(992) == 1500 and crsf.ticks_to_us(1811) == 2011


def test_parser_rc_and_link_statistics_with_garbage_and_splits():
    t = [0]
    p = crsf.Parser(lambda: t[0])
    ticks = [992] * 16
    ticks[4] = 1811
    rc = crsf.frame(crsf.TYPE_RC_CHANNELS, crsf.pack_channels(ticks))
    assert rc[0] == 0xC8 and rc[1] == 24 and len(rc) == 26
    ls = crsf.frame(crsf.TYPE_LINK_STATISTICS, bytes((60, 70, 98, 9, 0, 4, 2, 55, 100, 0xF6)))
    bad = bytearray(rc)
    bad[5] ^= 0x40
    stream = b'\x01\x02\xc8\xff' + bytes(bad) + rc + ls
    for i in range(0, len(stream), 5):
        p.feed(stream[i:i + 5])
    assert p.frames == 2 and p.crc_errors == 1 and p.length_errors >= 1
    assert p.channels_us[4] == 2011 and p.channels_us[0] == 1500 and len(p.channels_us) == 16
    assert p.link.uplink_rssi_dbm == (-60, -70) and p.link.uplink_lq == 98 and p.link.downlink_snr == -10
    assert p.link_up(100000, 250000) and not p.link_up(300000, 250000)
