# crossview workers with one GPU each (the NVIDIA device plugin's nvidia.com/gpu), from an image
# built with the CUDA wheels of torch (docker build --build-arg
# TORCH_INDEX=https://pypi.org/simple -t crossview:cuda .). Zero replicas until
# scaled: `kubectl scale deploy/crossview-worker-gpu --replicas=N`. Each trains runs of spec
# device auto on its GPU (CROSSVIEW_WORKER_DEVICE=cuda: it exits naming the problem if the pod
# sees none).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: crossview-worker-gpu
  labels: {app.kubernetes.io/name: crossview, app.kubernetes.io/component: worker-gpu}
spec:
  replicas: 0
  selector:
    matchLabels: {app.kubernetes.io/name: crossview, app.kubernetes.io/component: worker-gpu}
  template:
    metadata:
      labels: {app.kubernetes.io/name: crossview, app.kubernetes.io/component: worker-gpu}
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 1000
        runAsGroup: 1000
        fsGroup: 1000
      terminationGracePeriodSeconds: 120
      tolerations:
        - key: nvidia.com/gpu
          operator: Exists
          effect: NoSchedule
      containers:
        - name: worker
          image: crossview:cuda
          command: ["crossview", "worker", "--server", "http://crossview-server:8000", "--cache-dir", "/cache"]
          env:
            - name: CROSSVIEW_WORKER_TOKEN
              valueFrom:
                secretKeyRef: {name: crossview-worker-token, key: token}
            - name: CROSSVIEW_WORKER_DEVICE
              value: cuda
            - name: CROSSVIEW_WORKER_THREADS
              value: "4"
            # A spec's `init` file or `backbone_weights` is read only from here (worker.yaml).
            - name: CROSSVIEW_WORKER_WEIGHTS_DIRS
              value: /weights
          resources:
            requests: {cpu: "4", memory: 8Gi}
            limits:
              nvidia.com/gpu: 1
          securityContext:
            allowPrivilegeEscalation: false
          volumeMounts:
            - name: cache
              mountPath: /cache
            - name: weights
              mountPath: /weights
              readOnly: true
      volumes:
        - name: cache
          emptyDir: {}
        # Empty here: replace with a volume holding the lab's weights (worker.yaml says more).
        - name: weights
          emptyDir: {}
