#![no_main]
//! Mask PNGs, decoded as `voxkin carve` decodes them and carved by a small
//! two-camera rig.
use libfuzzer_sys::fuzz_target;
use std::sync::OnceLock;
use voxkin::carve::{CarveParams, Carver, MaskView};

fn carver() -> &'static Carver {
    static C: OnceLock<Carver> = OnceLock::new();
    C.get_or_init(|| {
        let toml = "[cam_0]\nname = \"a\"\nsize = [ 64, 48,]\nmatrix = [ [ 60.0, 0.0, 32.0,], [ 0.0, 60.0, 24.0,], [ 0.0, 0.0, 1.0,],]\ndistortions = [ 0.0, 0.0, 0.0, 0.0, 0.0,]\nrotation = [ 0.0, 0.0, 0.0,]\ntranslation = [ 0.0, 0.0, 2000.0,]\n\n[cam_1]\nname = \"b\"\nsize = [ 64, 48,]\nmatrix = [ [ 60.0, 0.0, 32.0,], [ 0.0, 60.0, 24.0,], [ 0.0, 0.0, 1.0,],]\ndistortions = [ 0.0, 0.0, 0.0, 0.0, 0.0,]\nrotation = [ 0.0, 1.5707963, 0.0,]\ntranslation = [ 0.0, 0.0, 2000.0,]\n";
        let rig = voxkin::calibration::parse_toml_rig(std::path::Path::new("rig.toml"), toml, Some(1.0)).unwrap();
        let grid = voxkin::grid::VoxelGrid::from_bounds([-300.0; 3], [300.0; 3], 50.0).unwrap();
        Carver::new(&rig.cameras, grid, CarveParams::default()).unwrap()
    })
}

fuzz_target!(|data: &[u8]| {
    let mut reader =
        image::ImageReader::with_format(std::io::Cursor::new(data), image::ImageFormat::Png);
    reader.limits(image::Limits::default());
    let Ok(img) = reader.decode() else { return };
    let m = img.to_luma8();
    let (w, h) = (m.width() as usize, m.height() as usize);
    let raw = m.into_raw();
    let view = MaskView::packed(&raw, w, h);
    let _ = carver().carve(&[view, view]);
});
