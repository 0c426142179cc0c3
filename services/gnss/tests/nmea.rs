//! The NMEA parser and reader on sentences written by hand, their checksums computed here.

use ins_gnss::time::{NS_PER_S, calendar_to_ns};
use ins_gnss::{
    CalendarDate, GnssConfig, GnssError, GnssErrorKind, GnssFix, GnssFormat, NmeaParser,
    NmeaReader, Quality,
};

/// `$body*hh\r\n`, the checksum computed here (XOR of the body's bytes).
fn s(body: &str) -> String {
    let c = body.bytes().fold(0u8, |c, b| c ^ b);
    format!("${body}*{c:02X}\r\n")
}

fn parse(text: &str) -> (Vec<Result<GnssFix, GnssError>>, NmeaParser) {
    parse_with(text, GnssConfig::default())
}

fn parse_with(text: &str, config: GnssConfig) -> (Vec<Result<GnssFix, GnssError>>, NmeaParser) {
    let mut p = NmeaParser::new("t.nmea", config);
    let mut out = p.push(text.as_bytes());
    out.extend(p.finish());
    (out, p)
}

fn fixes(items: Vec<Result<GnssFix, GnssError>>) -> Vec<GnssFix> {
    items.into_iter().map(|r| r.unwrap()).collect()
}

const GGA: &str = "GNGGA,193400.00,4005.79761,N,10508.84690,W,4,21,0.6,1622.1,M,-20.6,M,1.0,0000";
const RMC: &str = "GNRMC,193400.00,A,4005.79761,N,10508.84690,W,10.0,90.0,080725,,,R";

/// UTC 2025-07-08 `h:m:s` + 18 s, as GPS ns.
fn gps(h: u32, m: u32, s_ns: i64) -> i64 {
    calendar_to_ns(2025, 7, 8, h, m, s_ns).unwrap() + 18 * NS_PER_S
}

#[test]
fn one_epoch_of_gga_rmc_vtg_gst() {
    let text = [
        s(RMC),
        s("GPGSV,3,1,11,01,02,003,04"), // ignored type
        s(GGA),
        s("GNVTG,45.0,T,,M,,N,36.0,K,A"),
        s("GNGST,193400.00,0.5,0.1,0.1,0,0.012,0.011,0.025"),
    ]
    .concat();
    let (items, p) = parse(&text);
    let f = fixes(items);
    assert_eq!(f.len(), 1);
    let fix = &f[0];
    assert_eq!(fix.t_gps_ns, gps(19, 34, 0));
    assert_eq!(fix.gpst_calendar(), "2025/07/08 19:34:18.000");
    assert!((fix.latitude_deg() - (40.0 + 5.79761 / 60.0)).abs() < 1e-12);
    assert!((fix.longitude_deg() + (105.0 + 8.84690 / 60.0)).abs() < 1e-12);
    assert!((fix.height_m - 1601.5).abs() < 1e-9);
    assert_eq!(fix.quality, Quality::Fixed);
    assert_eq!(
        (fix.satellites, fix.age_s, fix.line),
        (Some(21), Some(1.0), 3)
    );
    assert_eq!(fix.sigma_enu_m, Some([0.011, 0.012, 0.025]));
    // VTG (36 km/h = 10 m/s at 45°) wins over RMC (10 kn at 90°).
    let v = fix.velocity.unwrap();
    let c = 10.0 * 45f64.to_radians().sin();
    assert!((v.enu_mps[0] - c).abs() < 1e-12 && (v.enu_mps[1] - c).abs() < 1e-12);
    assert!(!v.has_up);
    let st = p.stats();
    assert_eq!((st.lines, st.sentences, st.ignored, st.fixes), (5, 5, 1, 1));
}

#[test]
fn rmc_velocity_talkers_and_no_checksum() {
    let mut text = String::new();
    for (k, talker) in ["GP", "GN", "GL", "GA", "GB"].iter().enumerate() {
        let t = format!("1934{:02}.50", k);
        text += &s(&RMC
            .replace("GNRMC", &format!("{talker}RMC"))
            .replace("193400.00", &t));
        text += &s(&GGA
            .replace("GNGGA", &format!("{talker}GGA"))
            .replace("193400.00", &t));
    }
    // No checksum at all: accepted.
    text += "$GPGGA,193410.00,4005.79761,S,10508.84690,E,1,5,1.0,10.0,M,5.0,M,,\r\n";
    let (items, p) = parse(&text);
    let f = fixes(items);
    assert_eq!(f.len(), 6);
    for (k, fix) in f[..5].iter().enumerate() {
        assert_eq!(
            fix.t_gps_ns,
            gps(19, 34, k as i64 * NS_PER_S + NS_PER_S / 2)
        );
        // 10 kn due east.
        let v = fix.velocity.unwrap();
        assert!(
            (v.enu_mps[0] - 10.0 * 1852.0 / 3600.0).abs() < 1e-12,
            "{v:?}"
        );
        assert!(v.enu_mps[1].abs() < 1e-12);
    }
    let last = &f[5];
    assert!(last.latitude_rad < 0.0 && last.longitude_rad > 0.0);
    assert_eq!(
        (last.quality, last.height_m, last.sigma_enu_m),
        (Quality::Single, 15.0, None)
    );
    assert_eq!(last.velocity, None);
    assert_eq!(p.stats().bad_checksum, 0);
}

#[test]
fn bad_checksums_and_non_nmea_lines_are_counted_and_skipped() {
    let good = s(GGA);
    let bad = good.replace("*", "*0").replace("\r\n", "") + "\r\n"; // three hex digits
    let flipped = good.replace("4005.79761", "4005.79762");
    let text = [
        "hello world\n".to_string(),
        "\u{fffd}\u{0}binary\n".to_string(),
        "$\n".to_string(),
        "$gpgga,lower,case\n".to_string(),
        bad,
        flipped,
        s(RMC),
        good,
    ]
    .concat();
    let (items, p) = parse(&text);
    assert_eq!(fixes(items).len(), 1);
    let st = p.stats();
    assert_eq!((st.not_nmea, st.bad_checksum, st.fixes), (4, 2, 1), "{st}");
    assert!(
        st.first_not_nmea
            .as_deref()
            .unwrap()
            .starts_with("t.nmea:1: not NMEA"),
        "{st}"
    );
    let first = st.first_bad_checksum.as_deref().unwrap();
    assert!(first.starts_with("t.nmea:5: checksum: *0"), "{first}");
}

#[test]
fn gga_before_the_date_is_held_until_rmc() {
    // Two GGA-only epochs before midnight, then an RMC dated the next day just after it.
    let text = [
        s(&GGA.replace("193400.00", "235959.00")),
        s(&GGA.replace("193400.00", "235959.50")),
        s(&RMC
            .replace("193400.00", "000000.00")
            .replace("080725", "090725")),
        s(&GGA.replace("193400.00", "000000.00")),
        s(&GGA.replace("193400.00", "000000.50")),
    ]
    .concat();
    let (items, _) = parse(&text);
    let f = fixes(items);
    let day8 = calendar_to_ns(2025, 7, 8, 23, 59, 59 * NS_PER_S).unwrap() + 18 * NS_PER_S;
    let want = [
        day8,
        day8 + NS_PER_S / 2,
        day8 + NS_PER_S,
        day8 + 3 * NS_PER_S / 2,
    ];
    assert_eq!(f.iter().map(|f| f.t_gps_ns).collect::<Vec<_>>(), want);
    assert_eq!(f.iter().map(|f| f.line).collect::<Vec<_>>(), [1, 2, 4, 5]);
}

#[test]
fn configured_date_and_midnight_rollover() {
    let text = [
        s(&GGA.replace("193400.00", "235959.00")),
        s(&GGA.replace("193400.00", "000001.00")),
    ]
    .concat();
    let config = GnssConfig {
        nmea_date: Some(CalendarDate::new(2025, 7, 8).unwrap()),
        ..GnssConfig::default()
    };
    let (items, _) = parse_with(&text, config);
    let f = fixes(items);
    assert_eq!(f[1].t_gps_ns - f[0].t_gps_ns, 2 * NS_PER_S);
    assert_eq!(f[1].gpst_calendar(), "2025/07/09 00:00:19.000");
    // Without a date: an error per epoch at the end, naming its line.
    let (items, _) = parse(&text);
    assert_eq!(items.len(), 2);
    for (k, item) in items.iter().enumerate() {
        let e = item.as_ref().unwrap_err();
        assert_eq!(
            (e.kind(), e.line()),
            (GnssErrorKind::Header, Some(k as u64 + 1))
        );
        assert!(
            e.to_string().contains("date: this epoch has no date"),
            "{e}"
        );
    }
}

#[test]
fn no_fix_and_time_not_increasing() {
    let text = [
        s(RMC),
        s("GPGGA,193400.00,,,,,0,00,99.9,,,,,,"),
        s(&RMC.replace("193400.00", "193401.00")),
        s(&GGA.replace("193400.00", "193401.00")),
        s(&GGA.replace("193400.00", "193400.50")),
    ]
    .concat();
    let (items, p) = parse(&text);
    assert_eq!(p.stats().no_fix, 1);
    assert_eq!(items.len(), 2);
    assert!(items[0].is_ok());
    let e = items[1].as_ref().unwrap_err();
    assert_eq!(
        (e.kind(), e.line(), e.exit_code()),
        (GnssErrorKind::TimeNotIncreasing, Some(5), 25)
    );
    assert!(e.to_string().starts_with("t.nmea:5: time not increasing (2025/07/08 19:34:18.500 GPST after 2025/07/08 19:34:19.000 GPST)"), "{e}");
}

#[test]
fn bad_fields_name_line_and_field() {
    let cases = [
        (
            GGA.replace("4005.79761", "40O5.1"),
            GnssErrorKind::Malformed,
            "t.nmea:2: GGA latitude: not a number (\"40O5.1\")",
        ),
        (
            GGA.replace("4005.79761", "nan"),
            GnssErrorKind::NonFinite,
            "t.nmea:2: GGA latitude: not finite (\"nan\")",
        ),
        (
            GGA.replace("4005.79761", "4065.0"),
            GnssErrorKind::OutOfRange,
            "t.nmea:2: GGA latitude: 65 minutes is not below 60",
        ),
        (
            GGA.replace("4005.79761", "9105.0"),
            GnssErrorKind::OutOfRange,
            "t.nmea:2: GGA latitude: 91.08",
        ),
        (
            GGA.replace(",N,", ",X,"),
            GnssErrorKind::Malformed,
            "t.nmea:2: GGA latitude hemisphere: \"X\" is not N or S",
        ),
        (
            GGA.replace("193400.00", "256000.00"),
            GnssErrorKind::OutOfRange,
            "t.nmea:2: GGA time: 256000.00 is not a time of day",
        ),
        (
            GGA.replace("193400.00", "1934"),
            GnssErrorKind::Malformed,
            "t.nmea:2: GGA time: not a time hhmmss.sss (\"1934\")",
        ),
        (
            GGA.replace(",4,21,", ",x,21,"),
            GnssErrorKind::Malformed,
            "t.nmea:2: GGA quality: not a number (\"x\")",
        ),
        (
            GGA.replace("1622.1", "inf"),
            GnssErrorKind::NonFinite,
            "t.nmea:2: GGA altitude: not finite (\"inf\")",
        ),
        (
            "GNGGA,193400.00,4005.79761".to_string(),
            GnssErrorKind::Malformed,
            "t.nmea:2: GGA: 3 fields, expected at least 7",
        ),
        (
            RMC.replace("080725", "320725"),
            GnssErrorKind::OutOfRange,
            "t.nmea:2: RMC date: 320725 is not a date",
        ),
        (
            RMC.replace(",A,", ",Q,"),
            GnssErrorKind::Malformed,
            "t.nmea:2: RMC status: \"Q\" is not A or V",
        ),
        (
            RMC.replace("90.0", "400"),
            GnssErrorKind::OutOfRange,
            "t.nmea:2: RMC course: 400° is not in 0..360°",
        ),
        (
            "GNVTG,45.0,T,,M,,N,-3,K,A".to_string(),
            GnssErrorKind::OutOfRange,
            "t.nmea:2: VTG speed: -3 is negative",
        ),
        (
            "GNGST,193400.00,0.5,0.1,0.1,0,x,0.011,0.025".to_string(),
            GnssErrorKind::Malformed,
            "t.nmea:2: GST latitude sigma: not a number (\"x\")",
        ),
    ];
    for (body, kind, message) in cases {
        let text = format!("{}{}{}", s(RMC), s(&body), s(GGA));
        let (items, p) = parse(&text);
        let errors: Vec<&GnssError> = items.iter().filter_map(|r| r.as_ref().err()).collect();
        assert_eq!(errors.len(), 1, "{body}: {items:?}");
        let e = errors[0];
        assert_eq!(e.kind(), kind, "{e}");
        assert!(
            e.to_string().starts_with(message),
            "{e}\nexpected: {message}"
        );
        // The epoch still gives its fix from the good sentences.
        assert_eq!(p.stats().fixes, 1, "{body}");
        assert_eq!(p.stats().bad_sentences, 1);
    }
}

#[test]
fn bytes_in_any_pieces_give_the_same_fixes() {
    let mut text = String::new();
    for k in 0..20 {
        let t = format!("19340{}.{}0", k / 10, k % 10);
        text += &s(&RMC.replace("193400.00", &t));
        text += &s(&GGA.replace("193400.00", &t));
    }
    let (whole, _) = parse(&text);
    let whole = fixes(whole);
    assert_eq!(whole.len(), 20);
    for piece in [1, 2, 7, 64, 1000] {
        let mut p = NmeaParser::new("t.nmea", GnssConfig::default());
        let mut got = Vec::new();
        for chunk in text.as_bytes().chunks(piece) {
            got.extend(p.push(chunk));
        }
        got.extend(p.finish());
        assert_eq!(fixes(got), whole, "pieces of {piece}");
    }
    // Unix line ends and no line end at the very end work too.
    let unix = text.replace("\r\n", "\n");
    let (items, _) = parse(unix.trim_end());
    assert_eq!(fixes(items), whole);
}

#[test]
fn long_line_is_bounded_and_file_reader() {
    let mut text = s(RMC);
    text.push_str(&"$GPGGA,".repeat(200_000)); // 1.4 MB without a line end
    text.push('\n');
    text.push_str(&s(GGA));
    let (items, p) = parse(&text);
    assert_eq!(fixes(items).len(), 1);
    assert_eq!(p.stats().not_nmea, 1);
    let first = p.stats().first_not_nmea.clone().unwrap();
    assert!(
        first.starts_with("t.nmea:2: not NMEA: 1400000 bytes, longer than the limit of 1024"),
        "{first}"
    );

    let dir = std::env::temp_dir().join(format!("ins-gnss-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("drive.log");
    std::fs::write(&path, &text).unwrap();
    assert_eq!(GnssFormat::detect(&path).unwrap(), GnssFormat::Nmea);
    let reader = NmeaReader::open(&path, GnssConfig::default()).unwrap();
    assert_eq!(fixes(reader.collect()).len(), 1);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn format_detection() {
    assert_eq!(
        GnssFormat::from_content(b"\n  % GPST"),
        Some(GnssFormat::RtklibPos)
    );
    assert_eq!(
        GnssFormat::from_content(b"\xef\xbb\xbf$GPGGA"),
        Some(GnssFormat::Nmea)
    );
    assert_eq!(GnssFormat::from_content(b"2374 243258"), None);
    assert_eq!(
        GnssFormat::from_extension("a/b.POS"),
        Some(GnssFormat::RtklibPos)
    );
    for ext in ["nmea", "txt", "log"] {
        assert_eq!(
            GnssFormat::from_extension(format!("x.{ext}")),
            Some(GnssFormat::Nmea)
        );
    }
    assert_eq!(GnssFormat::from_extension("x.csv"), None);
}
