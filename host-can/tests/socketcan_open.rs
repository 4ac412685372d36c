//! Opening SocketCAN where there is none (this machine's kernel has no CAN) is an error value.
#![cfg(all(feature = "socketcan", target_os = "linux"))]

use std::time::Duration;

use vla_corrector_can::BusError;
use vla_corrector_can::transport::socketcan::SocketCanBus;

#[test]
fn opening_a_missing_interface_is_a_typed_error() {
    match SocketCanBus::open("vlac-nonexistent0", Duration::from_millis(50)) {
        Err(BusError::Open { target, .. }) => assert!(target.contains("vlac-nonexistent0")),
        Err(other) => panic!("unexpected error {other:?}"),
        Ok(_) => panic!("an interface that cannot exist opened"),
    }
    // can0 is absent here (no SocketCAN in this kernel); on a machine with a PiPER it may open.
    if let Err(e) = SocketCanBus::open("can0", Duration::from_millis(50)) {
        assert!(matches!(e, BusError::Open { .. }), "{e:?}");
        eprintln!("can0: {e}");
    }
}
