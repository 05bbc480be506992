fn main() {
    for p in [policy_core::Precision::Int8, policy_core::Precision::F32] {
        let w = firmware_host::fixtures::select_weights(&firmware_host::qemu::repo_root(), p).unwrap();
        println!("{p:?} {} {:08x}", w.bytes.len(), policy_core::golden::weights_id(&w.bytes));
    }
}
