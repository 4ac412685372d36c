//! Opening SocketCAN where there is none (this machine's kernel has no CAN) is an error value.
#![cfg(all(feature = "socketcan", target_os = "linux"))]

use std::time::Duration;

use vla_corrector_can::BusError;
use vla_corrector_can::transport::socketcan::SocketCanBus;

#[test]
fn opening_a_missing_interface_is_a_typed_error() {
    match SocketCanBus::open("vlac-nonexistent0", Duration::from_millis(50)) {
        Err(e @ BusError::Open { .. }) => {
            // The interface and the OS's own words ("No such device (os error 19)"), not Rust's debug
            // form of the error number ("uncategorized error (os error Some(19))").
            let text = e.to_string();
            assert!(text.starts_with("cannot open socketcan vlac-nonexistent0: "), "{text}");
            assert!(text.contains("(os error ") && !text.contains("Some("), "{text}");
        }
        Err(other) => panic!("unexpected error {other:?}"),
        Ok(_) => panic!("an interface that cannot exist opened"),
    }
    // can0 is absent here (no SocketCAN in this kernel); on a machine with a PiPER it may open.
    if let Err(e) = SocketCanBus::open("can0", Duration::from_millis(50)) {
        assert!(matches!(e, BusError::Open { .. }), "{e:?}");
        eprintln!("can0: {e}");
    }
}
