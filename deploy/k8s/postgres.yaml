# In-cluster Postgres for crossview (skip this file to use an external database: put its URL in
# the crossview-database Secret). The password is the Secret's, never this file's:
#   kubectl create secret generic crossview-database \
#     --from-literal=password="$(openssl rand -hex 24)" \
#     --from-literal=url=postgresql+psycopg://crossview@crossview-postgres:5432/crossview
# (docs/service.md, "Kubernetes").
apiVersion: v1
kind: Service
metadata:
  name: crossview-postgres
  labels: {app.kubernetes.io/name: crossview, app.kubernetes.io/component: postgres}
spec:
  selector: {app.kubernetes.io/name: crossview, app.kubernetes.io/component: postgres}
  ports:
    - name: postgres
      port: 5432
      targetPort: postgres
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: crossview-postgres
  labels: {app.kubernetes.io/name: crossview, app.kubernetes.io/component: postgres}
spec:
  serviceName: crossview-postgres
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: crossview, app.kubernetes.io/component: postgres}
  template:
    metadata:
      labels: {app.kubernetes.io/name: crossview, app.kubernetes.io/component: postgres}
    spec:
      containers:
        - name: postgres
          image: postgres:15
          ports:
            - name: postgres
              containerPort: 5432
          env:
            - name: POSTGRES_USER
              value: crossview
            - name: POSTGRES_DB
              value: crossview
            - name: POSTGRES_PASSWORD
              valueFrom:
                secretKeyRef: {name: crossview-database, key: password}
            - name: PGDATA  # a subfolder: the volume's root may hold lost+found
              value: /var/lib/postgresql/data/pgdata
          readinessProbe:
            exec:
              command: ["pg_isready", "-U", "crossview", "-d", "crossview"]
            periodSeconds: 5
          livenessProbe:
            exec:
              command: ["pg_isready", "-U", "crossview", "-d", "crossview"]
            periodSeconds: 20
            failureThreshold: 6
          resources:
            requests: {cpu: 250m, memory: 256Mi}
          volumeMounts:
            - name: pgdata
              mountPath: /var/lib/postgresql/data
  volumeClaimTemplates:
    - metadata:
        name: pgdata
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests: {storage: 10Gi}
