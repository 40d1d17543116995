//! Inputs shared by the benchmarks: frame pairs rendered by the synthetic scene.

use skywatch_sim::{CameraRenderer, Scene, SceneConfig};

/// Two consecutive frames of camera 0 of the default scene at `width x height`.
pub fn frame_pair(width: u32, height: u32) -> (Vec<u8>, Vec<u8>) {
    let scene = Scene::new(&SceneConfig {
        cameras: 1,
        width,
        height,
        ..Default::default()
    })
    .expect("scene");
    let r = CameraRenderer::new(&scene, 0).expect("camera");
    let mut a = vec![0u8; (width * height) as usize];
    let mut b = a.clone();
    r.render(300, &mut a, width as usize);
    r.render(301, &mut b, width as usize);
    (a, b)
}
